"""Live view of the team in a browser (Viser): the scene, link health, errors, controls.

The GCS's control loop hands the viewer one :class:`ViewerFrame` per cycle with
:meth:`Viewer.update`, which only stores a reference (the newest frame wins), so the
loop never waits on rendering. A viewer thread wakes at ``render_hz`` (30 Hz), reads
the newest frame and moves the scene's existing nodes (positions and quaternions);
nothing is rebuilt per frame. Heavier updates (trails, charts, the health and metrics
text) run at lower rates on staggered ticks, so no single tick is long: the viewer
shares the GIL with the control loop and a long tick would show up as loop jitter.

Scene state, trails and chart history live on the server (viser keeps the scene and
GUI state and replays it to every new client), so a page opened mid-run shows the
current scene and the recent history.

The parts, one module each:

- :mod:`.frame`: :class:`ViewerFrame`, what the GCS fills;
- :mod:`.scene`: the 3-D scene (lab, vehicles, references, trails) and its geometry;
- :mod:`.charts`: the live uPlot tracking-error charts (and what they may be sent);
- :mod:`.panel`: the panel's text (phase, clock, link health, metrics);
- :mod:`.controls`: Start / Land / Stop and the rule of :func:`controls_enabled`;
- :mod:`.server`: :class:`Viewer`, the server, the page's layout and the render thread.

Only the names below are public; import them from this package.
"""

from gcs.adapters.viewer.controls import ACTIONS, controls_enabled, is_loopback_host
from gcs.adapters.viewer.frame import ViewerFrame
from gcs.adapters.viewer.panel import health_markdown, metrics_markdown
from gcs.adapters.viewer.scene import quadrotor_mesh, yaw_to_wxyz
from gcs.adapters.viewer.server import Viewer

__all__ = [
    "ACTIONS",
    "Viewer",
    "ViewerFrame",
    "controls_enabled",
    "health_markdown",
    "is_loopback_host",
    "metrics_markdown",
    "quadrotor_mesh",
    "yaw_to_wxyz",
]
