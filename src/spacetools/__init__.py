"""SpaceTools: tool-augmented spatial reasoning via Double Interactive RL, and the Toolshed platform."""

import os
import sys
from importlib.metadata import PackageNotFoundError, version

# Ray reads RAY_AUTH_MODE when it is imported, and the cluster's processes read it when they start. Set here, before
# any of our modules imports Ray, Toolshed's local clusters start without token auth (a caller's own setting wins).
# Set once Ray is imported, the client and the cluster would read two modes and every start would fail (it was set
# in ensure_ray, and so they did), so then it is left alone.
if "ray" not in sys.modules:
    os.environ.setdefault("RAY_AUTH_MODE", "disabled")

try:
    __version__ = version("spacetools")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0"
