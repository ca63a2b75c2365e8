"""Pictures: frames and GIFs of grid worlds, and the paper's static figures.

Pure functions over numpy arrays; matplotlib through its Agg canvas only (no
pyplot state, no figures left open); every file is written atomically.
"""
from . import frames
from .frames import (
    FALLBACK_COLORS,
    FrameRenderer,
    Human,
    render_frame,
    save_gif,
    save_png,
)
from .plots import (
    plot_activation,
    plot_reward_maps,
    plot_scaling,
    plot_series,
    plot_training_curve,
)

__all__ = [*frames.__all__, "plot_reward_maps", "plot_training_curve", "plot_activation", "plot_series", "plot_scaling"]
