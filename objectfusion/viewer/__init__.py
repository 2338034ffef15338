"""Browse ObjectFusion maps in the browser (viser).

- ``serve(run_dir, host, port)``: what ``objectfusion view DIR`` calls; blocks until Ctrl-C.
- ``RunViewer``: the same, non-blocking (``start()`` / ``stop()``), for tests and notebooks.
- ``LiveView``: fed frame by frame by the pipeline during ``objectfusion run ... --view``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

from objectfusion.viewer.app import RunViewer
from objectfusion.viewer.config import ViewerConfig
from objectfusion.viewer.live import LiveView

__all__ = ["serve", "RunViewer", "LiveView", "ViewerConfig"]


def serve(run_dir: str | Path, host: str = "127.0.0.1", port: int = 8080,
          config: Optional[ViewerConfig] = None, block: bool = True) -> RunViewer:
    """Serve the run folder ``run_dir`` at http://host:port (prints the URL).

    ``block=True`` runs until Ctrl-C (driving playback); ``block=False`` returns the started viewer.
    """
    viewer = RunViewer(run_dir, config=config, host=host, port=port).start()
    if block:
        viewer.run_forever()
    return viewer
