"""``ferhal view``: a live web page of the cameras, the model's output, the robots' faces and the nodes.

:mod:`ferhal.view.state` is the pure core (bus messages in, bounded JSON items out); the web server
(:mod:`ferhal.view.server`, aiohttp, the optional extra ``view``) and the command line are shells.
"""

from __future__ import annotations

DEFAULT_PORT = 8420

__all__ = ["DEFAULT_PORT"]
