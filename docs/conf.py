"""Sphinx configuration of the mlvjax documentation site (MyST markdown, executed notebooks,
an API reference from the docstrings). Build: ``python -m sphinx -W -b html docs
docs/_build/html`` (warnings are errors, as in CI)."""

import mlvjax

project = "mlvjax"
author = "The mlvjax developers"
release = version = mlvjax.__version__
copyright = "2026, the mlvjax developers"

extensions = ["myst_nb", "sphinx.ext.autodoc", "sphinx.ext.mathjax", "sphinx.ext.viewcode"]
source_suffix = {".md": "myst-nb", ".ipynb": "myst-nb"}
exclude_patterns = ["_build", "**.ipynb_checkpoints", "jupyter_execute"]
myst_enable_extensions = ["dollarmath", "colon_fence"]
myst_heading_anchors = 3

# the tutorials run at every build: a notebook that fails fails the build
nb_execution_mode = "force"
nb_execution_timeout = 600
nb_execution_raise_on_error = True
nb_merge_streams = True

autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_preserve_defaults = True  # defaults as written (rtol=1e-8), not as reprs
autodoc_default_options = {"members": True, "undoc-members": False, "show-inheritance": False}

html_theme = "furo"
html_title = f"mlvjax {release}"
html_static_path = []


def _docstring_as_text(app, what, name, obj, options, lines):
    """mlvjax's docstrings are plain text laid out by hand (``name: what it is`` lists,
    formulas such as |v1| or v1^3 * t), not reStructuredText: show each as it is written,
    in a literal block, rather than reflow it into markup it was not written in."""
    if not any(line.strip() for line in lines):
        return
    text = [line.replace("``", "") for line in lines]
    lines[:] = [".. code-block:: text", ""] + ["    " + line for line in text] + [""]


def setup(app):
    app.connect("autodoc-process-docstring", _docstring_as_text)
