"""Sphinx configuration of the roverd handbook (MyST Markdown).

Build from the checkout's root:
    .venv/bin/sphinx-build -W --keep-going -n -b html docs /tmp/docs-html
"""

project = "roverd"
extensions = ["myst_parser"]
myst_enable_extensions = ["dollarmath"]
myst_heading_anchors = 3
source_suffix = {".md": "markdown"}
html_theme = "alabaster"
exclude_patterns = ["_build", "schemas"]
