"""The operator's Start / Land / Stop buttons and the rule for when they act.

A press puts ``'start' | 'land' | 'stop'`` in a thread-safe queue that the GCS drains
with :meth:`Controls.take_requests` (through :meth:`Viewer.take_requests`). With
``controls = "auto"`` the buttons act only when the page is served on loopback, since
anyone who can reach the page can press them.
"""

from __future__ import annotations

import ipaddress
import queue
from typing import Any, Literal

ACTIONS: tuple[str, ...] = ("start", "land", "stop")
"""What the operator's buttons put in the request queue."""


def is_loopback_host(host: str) -> bool:
    """True for a loopback address (127.0.0.0/8, ``::1``) or the name ``localhost``.

    Pure: no name is resolved. Anything else, the wildcard ``0.0.0.0`` and ``""``
    (every interface) included, is not loopback.
    """
    h = host.strip().lower()
    if h.startswith("[") and h.endswith("]"):
        h = h[1:-1]
    if h == "localhost" or h.endswith(".localhost"):
        return True
    try:
        return ipaddress.ip_address(h).is_loopback
    except ValueError:
        return False


def controls_enabled(controls: Literal["auto", "on", "off"] | str, host: str) -> bool:
    """Whether the Start/Land/Stop buttons act: ``on``/``off`` force it, ``auto`` means
    on only when the viewer is bound to loopback (see :func:`is_loopback_host`)."""
    if controls == "on":
        return True
    if controls == "off":
        return False
    if controls == "auto":
        return is_loopback_host(host)
    raise ValueError(f"controls must be 'auto', 'on' or 'off', got {controls!r}")


class Controls:
    """The three buttons on the panel (added where the caller's GUI context is) and
    the queue their presses go to."""

    def __init__(self, gui: Any, *, enabled: bool, setting: str, host: str) -> None:
        self.enabled = enabled
        self._requests: queue.SimpleQueue[str] = queue.SimpleQueue()
        if enabled:
            hint = None
        elif setting == "off":
            hint = 'Controls are off (viewer.controls = "off")'
        else:
            hint = f"Controls are off: the page is served on {host}, not on loopback"
        self.buttons: dict[str, Any] = {}
        for action, label, color in (("start", "Start", "green"), ("land", "Land", "orange"), ("stop", "Stop", "red")):
            b = gui.add_button(label, color=color, disabled=not enabled, hint=hint)
            b.on_click(lambda _event, a=action: self._on_button(a))
            self.buttons[action] = b
        if hint is not None:
            gui.add_markdown(f"*{hint}*")

    def _on_button(self, action: str) -> None:
        # The buttons are disabled on the page when controls are off; this check also
        # covers a client that sends a click for a disabled button anyway.
        if self.enabled:
            self._requests.put(action)

    def take_requests(self) -> list[str]:
        """Actions pressed since the last call, oldest first."""
        out: list[str] = []
        while True:
            try:
                out.append(self._requests.get_nowait())
            except queue.Empty:
                return out
