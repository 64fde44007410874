"""Sphinx configuration of the sb3-qtopt documentation (``python -m sphinx -W -b html docs docs/_build/html``)."""

import importlib.util
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
# The package is imported from the checkout, installed or not; _ext holds this site's own directives.
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE / "_ext"))

from sb3_qtopt.version import __version__  # noqa: E402 (after the path set-up)

project = "sb3-qtopt"
author = "the sb3-qtopt developers"
copyright = "the sb3-qtopt developers"
version = release = __version__

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.viewcode",
    "sb3_api",
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
exclude_patterns = ["_build", "Thumbs.db", ".DS_Store"]
# Command-line flags stay "--flag", not an en dash
smartquotes = False

myst_enable_extensions = ["colon_fence", "deflist"]
myst_heading_anchors = 3

html_theme = "sphinx_rtd_theme"
html_title = f"sb3-qtopt {release}"

autodoc_default_options = {"member-order": "bysource"}
autodoc_typehints = "description"
autodoc_class_signature = "separated"
# Optional dependencies: the API pages build without them (their modules import them lazily or at the top).
OPTIONAL = ("ray", "minari", "gymnasium_robotics", "mujoco")
autodoc_mock_imports = [name for name in OPTIONAL if importlib.util.find_spec(name) is None]
