"""Progress of long operators, one helper for all of them: the window manager's progress indicator in the UI
(``window_manager.progress_begin/update/end``), and the same steps as lines on stderr when Blender runs in the
background (``python -m cli``, ``blender -c orthoface``, a farm), so a long take never looks hung.

    with Progress(context, "Fit Curves", len(regions)) as progress:
        for i, region in enumerate(regions):
            progress.step(i, region)
            ...

Lines in the background read ``orthoface: Fit Curves 3/10: jaw`` and, at the end, ``orthoface: Fit Curves:
done in 4.2 s``; at most one line per ``BACKGROUND_INTERVAL`` seconds (the first and the last step always).
Operators whose work is short on every take need none.
"""

from __future__ import annotations

import sys
import time

import bpy

BACKGROUND_INTERVAL = 1.0        # seconds between progress lines in the background


class Progress:
    """A context manager: ``progress_begin`` on entry, ``step`` per unit of work, ``progress_end`` always."""

    def __init__(self, context, title: str, total: int):
        self.title = title
        self.total = max(int(total), 1)
        self.window_manager = getattr(context, "window_manager", None)
        self.background = bool(bpy.app.background)
        self.start = self.last_line = 0.0

    def __enter__(self) -> Progress:
        self.start = time.perf_counter()
        self.last_line = -BACKGROUND_INTERVAL
        if self.window_manager is not None and not self.background:
            self.window_manager.progress_begin(0, self.total)
        return self

    def step(self, done: int, what: str = "") -> None:
        """``done`` units finished so far (0-based index of the one starting now); ``what`` names it."""
        done = min(max(int(done), 0), self.total)
        if self.window_manager is not None and not self.background:
            self.window_manager.progress_update(done)
            return
        now = time.perf_counter() - self.start
        if self.background and (now - self.last_line >= BACKGROUND_INTERVAL or done in (0, self.total - 1)):
            self.last_line = now
            label = f": {what}" if what else ""
            print(f"orthoface: {self.title} {done + 1}/{self.total}{label}", file=sys.stderr, flush=True)

    def __exit__(self, kind, error, traceback) -> bool:
        if self.window_manager is not None and not self.background:
            self.window_manager.progress_end()
        elif self.background and kind is None and time.perf_counter() - self.start >= BACKGROUND_INTERVAL:
            print(f"orthoface: {self.title}: done in {time.perf_counter() - self.start:.1f} s", file=sys.stderr,
                  flush=True)
        return False
