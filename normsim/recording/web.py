"""The browser front-end of ``normsim play``: a page on 127.0.0.1 and a small JSON API over a ``PlaySession``.

Served by the standard library's ``http.server``: the page is one person on their own machine,
a few requests a second, so a server library (and a dependency that every install of normsim
would carry) buys nothing here. The server only listens on 127.0.0.1.

API (JSON in and out; an error is ``{"error": "..."}`` with status 400 or 409 and changes nothing):
``POST /api/open {"tab", "take_over"}`` claims the game for a tab (a second tab is told another
one drives it, and may take over: the episode in progress goes on); ``POST /api/step {"tab",
"episode", "key"}`` plays one key; ``POST /api/next {"tab"}`` starts the next episode;
``GET /api/state``; ``GET /frame.png`` (the grid as the GIF frames draw it).
"""
from __future__ import annotations

import io
import json
import secrets
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any, Callable

from normsim.errors import NormsimError
from normsim.recording.session import PlayError, PlaySession

MAX_BODY = 10_000  # bytes of a request body


class Game:
    """The session behind the server, one request at a time, and which tab drives it."""

    def __init__(self, session: PlaySession):
        self.session = session
        self.lock = threading.Lock()
        self.tab: str | None = None
        self.done = threading.Event()  # set once the reply saying the last episode is saved has been sent

    def open(self, tab: str | None, take_over: bool) -> dict[str, Any]:
        if self.tab is not None and tab != self.tab and not take_over:
            where = f"recording into {self.session.store.path}" if self.session.store else "playing"
            raise Conflict(f"another tab is already {where}: take over here (the episode in progress goes on "
                           f"and nothing is lost), or close this tab")
        if tab is None or tab != self.tab:
            tab = secrets.token_hex(8)
        self.tab = tab
        if self.session.episode < 0:
            self.session.reset()
        return {"tab": tab, **self.state()}

    def _check_tab(self, tab: Any) -> None:
        if tab != self.tab:
            raise Conflict("another tab took over this game: reload this page to take it back")

    def step(self, tab: Any, episode: Any, key: Any) -> dict[str, Any]:
        self._check_tab(tab)
        if not isinstance(key, str):
            raise PlayError("expected a key")
        if not isinstance(episode, int) or isinstance(episode, bool):
            raise PlayError("expected the episode number the key is meant for")
        action = self.session.action_for_key(key)
        events = self.session.step(action, episode=episode)
        return {"events": events, **self.state()}

    def next(self, tab: Any) -> dict[str, Any]:
        self._check_tab(tab)
        self.session.reset()
        return self.state()

    def state(self) -> dict[str, Any]:
        return {**self.session.state(), "driven": self.tab is not None}


class Conflict(PlayError):
    """A request from a tab that does not drive the game (HTTP 409)."""


def _handler(game: Game, page: str) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        timeout = 10  # seconds a connection may sit silent: a stalled client cannot hold the server's exit

        def log_message(self, format: str, *args: Any) -> None:  # (no line per request on the terminal)
            pass

        def do_GET(self) -> None:
            path = self.path.split("?", 1)[0]
            if path == "/":
                self._send(HTTPStatus.OK, page.encode("utf-8"), "text/html; charset=utf-8")
            elif path == "/api/state":
                with game.lock:
                    self._json(HTTPStatus.OK, game.state())
            elif path == "/frame.png":
                with game.lock:
                    frame = game.session.frame()
                self._send(HTTPStatus.OK, _png(frame), "image/png")
            else:
                self._json(HTTPStatus.NOT_FOUND, {"error": f"no page {path[:80]}"})

        def do_POST(self) -> None:
            path = self.path.split("?", 1)[0]
            actions: dict[str, Callable[[dict], dict]] = {
                "/api/open": lambda body: game.open(body.get("tab"), bool(body.get("take_over"))),
                "/api/step": lambda body: game.step(body.get("tab"), body.get("episode"), body.get("key")),
                "/api/next": lambda body: game.next(body.get("tab")),
            }
            if path not in actions:
                self._json(HTTPStatus.NOT_FOUND, {"error": f"no API {path[:80]}"})
                return
            try:
                body = self._body()
                with game.lock:
                    self._json(HTTPStatus.OK, actions[path](body))
                    if game.session.over:  # (after the reply is sent: the server stops once the last episode is saved)
                        game.done.set()
            except Conflict as error:
                with game.lock:
                    self._json(HTTPStatus.CONFLICT, {"error": error.message, **game.state()})
            except NormsimError as error:  # a bad key, a finished episode, a file that cannot be written
                with game.lock:
                    self._json(HTTPStatus.BAD_REQUEST, {"error": error.one_line(), **game.state()})

        def _body(self) -> dict[str, Any]:
            length = int(self.headers.get("Content-Length") or 0)
            if length > MAX_BODY:
                raise PlayError(f"request body of {length} bytes, more than {MAX_BODY}")
            try:
                body = json.loads(self.rfile.read(length) or b"{}")
            except ValueError:
                raise PlayError("the request body is not JSON") from None
            if not isinstance(body, dict):
                raise PlayError("the request body must be a JSON object")
            return body

        def _json(self, status: HTTPStatus, value: dict[str, Any]) -> None:
            self._send(status, json.dumps(value).encode("utf-8"), "application/json")

        def _send(self, status: HTTPStatus, data: bytes, kind: str) -> None:
            self.send_response(status)
            self.send_header("Content-Type", kind)
            self.send_header("Content-Length", str(len(data)))
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            self.wfile.write(data)

    return Handler


def _png(frame: Any) -> bytes:
    import imageio.v3 as iio

    buffer = io.BytesIO()
    iio.imwrite(buffer, frame, extension=".png")
    return buffer.getvalue()


def make_server(session: PlaySession, port: int) -> tuple[ThreadingHTTPServer, Game]:
    """The server on 127.0.0.1:``port`` (0: a free port); a port in use is a NormsimError."""
    game = Game(session)
    try:
        server = ThreadingHTTPServer(("127.0.0.1", port), _handler(game, PAGE))
    except OSError as error:
        raise NormsimError(f"cannot serve on 127.0.0.1:{port}: {error.strerror or error} (pass another --port; 0 picks a free one)",
                           field="--port") from None
    # Requests in flight finish before the process exits (server_close joins them): a daemon thread still
    # drawing a frame while the interpreter shuts down aborts it (SIGABRT, seen under load).
    server.daemon_threads = False
    return server, game


def serve(session: PlaySession, port: int, announce: Callable[[str], None] = print) -> None:
    """Serve until the last episode is saved (``--episodes``) or Ctrl-C."""
    server, game = make_server(session, port)
    url = f"http://127.0.0.1:{server.server_address[1]}/"
    announce(url)
    watcher = threading.Thread(target=lambda: (game.done.wait(), server.shutdown()), daemon=True)
    watcher.start()
    try:
        server.serve_forever(poll_interval=0.2)
    finally:
        server.server_close()


PAGE = r"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>normsim play</title>
<style>
 body { font: 14px system-ui, sans-serif; margin: 16px; color: #222; }
 #wrap { display: flex; gap: 20px; align-items: flex-start; }
 #frame { border: 1px solid #ccc; image-rendering: auto; }
 h1 { font-size: 18px; margin: 0 0 8px; } h2 { font-size: 14px; margin: 12px 0 4px; }
 #message { min-height: 20px; padding: 4px 8px; margin: 6px 0; }
 #message.error { background: #fde2e1; color: #8a1c14; } #message.info { background: #e6f2e6; }
 table { border-collapse: collapse; } td, th { padding: 2px 8px; border-bottom: 1px solid #eee; text-align: left; }
 #events { font-family: ui-monospace, monospace; font-size: 12px; max-height: 260px; overflow-y: auto;
           background: #f7f7f7; padding: 6px; width: 430px; }
 #events div.violated { color: #b00020; font-weight: bold; } #events div.fulfilled { color: #1b7f1b; }
 #keys, #metrics { font-size: 13px; } button { margin-top: 4px; }
</style></head>
<body>
<h1>normsim play: <span id="title"></span></h1>
<div id="keys"></div>
<div id="message"></div>
<div id="wrap">
 <img id="frame" alt="the grid" width="480" height="458">
 <div>
  <div id="episode"></div>
  <h2>Entities</h2><table id="entities"></table>
  <h2>Active norm instances</h2><div id="active"></div>
  <h2>Events</h2><div id="events"></div>
  <h2>Metrics of the last episode</h2><div id="metrics">none yet</div>
  <button id="next" hidden>next episode (Enter)</button>
  <button id="takeover" hidden>take over here</button>
 </div>
</div>
<script>
let tab = sessionStorage.getItem("normsim-tab"), state = null, frameCount = 0, chain = Promise.resolve();
const $ = id => document.getElementById(id);
function say(text, kind) { const m = $("message"); m.textContent = text || ""; m.className = text ? kind : ""; }
async function call(path, body) {
  const response = await fetch(path, {method: "POST", headers: {"Content-Type": "application/json"},
                                      body: JSON.stringify(body)});
  const data = await response.json();
  if (data.scenario) show(data);
  if (!response.ok) { say(data.error, "error"); if (response.status === 409) $("takeover").hidden = false; return null; }
  return data;
}
function text(value) { return value === null || value === undefined ? "n/a" : (typeof value === "number" ? value.toFixed(3) : String(value)); }
function show(s) {
  state = s;
  $("title").textContent = s.scenario + (s.recording ? "  (recording into " + s.recording.split("/").pop() + ", " + s.saved + " episodes saved)" : "");
  $("keys").textContent = "keys: " + Object.entries(s.keys).map(([k, a]) => k + " " + a).join(",  ") + ";  Enter: next episode";
  $("episode").textContent = "episode " + s.episode + "  t = " + s.t + " / " + s.horizon +
     (s.finished ? "  (finished)" : "") + (s.over ? "  all episodes recorded: you may close this page" : "");
  const rows = s.entities.map(e => "<tr><td>" + e.label + "</td><td>(" + e.x + ", " + e.y + ")</td><td><b>" + e.status +
     "</b></td><td>" + Object.entries(e.fields).map(([k, v]) => k + "=" + v).join(" ") + "</td></tr>");
  $("entities").innerHTML = "<tr><th>who</th><th>cell</th><th>status</th><th>fields</th></tr>" + rows.join("");
  $("active").textContent = s.active.length ? s.active.join(",  ") : "none";
  const events = $("events");
  events.innerHTML = s.events.map(line => {
    const kind = line.includes(" violated ") ? "violated" : (line.includes(" fulfilled ") ? "fulfilled" : "");
    return "<div class='" + kind + "'>" + line.replace(/</g, "&lt;") + "</div>"; }).join("");
  events.scrollTop = events.scrollHeight;
  if (s.last) $("metrics").innerHTML = "episode " + s.last.episode + " (" + s.last.steps + " steps): " +
     Object.entries(s.last.metrics).map(([k, v]) => "<span title='" + (s.metric_meanings[k] || "") + "'>" + k + " " + text(v) + "</span>").join(",  ");
  $("next").hidden = !(s.finished && !s.over);
  $("frame").src = "/frame.png?n=" + (frameCount++);
  $("frame").dataset.t = s.t;
}
async function open(takeOver) {
  const data = await call("/api/open", {tab: tab, take_over: takeOver});
  if (data) { tab = data.tab; sessionStorage.setItem("normsim-tab", tab); $("takeover").hidden = true; say("", ""); }
}
async function press(key) {
  if (!state || !tab) return;
  if (key === "Enter") {
    if (state.finished && !state.over && await call("/api/next", {tab: tab})) say("", "");
    return;
  }
  const data = await call("/api/step", {tab: tab, episode: state.episode, key: key});
  if (data) say(data.finished ? "episode finished" + (data.recording ? " and saved" : "") +
                (data.over ? "" : ": press Enter for the next") : "", "info");
}
document.addEventListener("keydown", event => {
  const key = event.key.length === 1 ? event.key.toLowerCase() : event.key;
  if (key.length !== 1 && !key.startsWith("Arrow") && key !== "Enter") return;  // Shift, Tab, ...: not for the game
  if (key.startsWith("Arrow") || key === " ") event.preventDefault();  // (no scrolling)
  chain = chain.then(() => press(key)).catch(error => say("lost the server: " + error, "error"));  // in order, one at a time
});
$("next").onclick = () => { chain = chain.then(() => press("Enter")); };
$("takeover").onclick = () => { chain = chain.then(() => open(true)); };
open(false);
</script></body></html>
"""
