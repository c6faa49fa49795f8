"""Sphinx configuration of the sb3_softconstraint documentation (Sphinx + MyST + the Read the Docs theme).

Build: ``python -m sphinx -W --keep-going -b html docs docs/_build/html`` (needs the ``docs`` extra).
"""

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import sb3_softconstraint  # noqa: E402

project = "sb3_softconstraint"
author = "sb3_softconstraint contributors"
copyright = "sb3_softconstraint contributors"
release = sb3_softconstraint.__version__
version = release

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.mathjax",
    "sphinx.ext.napoleon",  # the Google-style (Args:) docstrings of common/demos.py and common/mmd.py
    "sphinx.ext.viewcode",
    "myst_parser",
]
try:  # optional, as in sb3-contrib's docs
    import sphinx_copybutton  # noqa: F401

    extensions.append("sphinx_copybutton")
except ImportError:
    pass

source_suffix = {".md": "markdown"}
master_doc = "index"
language = "en"
exclude_patterns = ["_build"]

myst_enable_extensions = ["colon_fence", "deflist", "dollarmath"]
myst_heading_anchors = 3

autodoc_typehints = "description"
autodoc_member_order = "bysource"
autodoc_default_options = {"show-inheritance": True}

html_theme = "sphinx_rtd_theme"
html_title = f"sb3_softconstraint {release}"
pygments_style = "sphinx"
