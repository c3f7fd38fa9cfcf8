"""Sphinx configuration of the mlvjax documentation site (MyST markdown, executed notebooks,
an API reference from the docstrings). Build: ``python -m sphinx -W -b html docs
docs/_build/html`` (warnings are errors, as in CI)."""

import re

from sphinx.ext.napoleon import Config
from sphinx.ext.napoleon.docstring import NumpyDocstring

import mlvjax

project = "mlvjax"
author = "The mlvjax developers"
release = version = mlvjax.__version__
copyright = "2026, the mlvjax developers"

extensions = [
    "myst_nb",
    "sphinx.ext.autodoc",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
]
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
autodoc_typehints_description_target = "documented_params"  # types on the listed entries
autodoc_preserve_defaults = True  # defaults as written (rtol=1e-8), not as reprs
autodoc_default_options = {"members": True, "undoc-members": False, "show-inheritance": False}

html_theme = "furo"
html_title = f"mlvjax {release}"
html_static_path = []


_SECTION = re.compile(r"^(Parameters|Attributes|Returns)$")
_LITERAL = re.compile(r"(``.*?``)")
# reStructuredText's markup in plain-text formulas: |v1|, *batch, v1^3 * t, Sigma_+
_MARKUP = re.compile(r"([|*\\])|(?<=\w)_(?=[^\w{]|$)")
_NUMPY = Config(napoleon_use_ivar=True)  # Attributes as fields, not duplicate entries


def _one_name_per_attribute(lines: list[str]) -> list[str]:
    """``a, b`` under Attributes as two entries with the same text (napoleon reads several
    names only under Parameters)."""
    out, section, i = [], None, 0
    while i < len(lines):
        line = lines[i]
        if (
            i + 1 < len(lines)
            and _SECTION.match(line.strip())
            and set(lines[i + 1].strip()) == {"-"}
        ):
            section = line.strip()
        names = line.split(",")
        if section == "Attributes" and line[:1].strip() and len(names) > 1:
            j = i + 1
            while j < len(lines) and (not lines[j].strip() or lines[j][:1].isspace()):
                j += 1
            for name in names:
                out += [name.strip(), *lines[i + 1 : j]]
            i = j
            continue
        out.append(line)
        i += 1
    return out


def _escaped(line: str) -> str:
    parts = _LITERAL.split(line)
    return "".join(p if p.startswith("``") else _MARKUP.sub(r"\\\g<0>", p) for p in parts)


def _docstring_as_text(app, what, name, obj, options, lines):
    """mlvjax writes its formulas as plain text (|v1|, v1^3 * t, sum_{j<i}), as help()
    shows them. A docstring with numpy-style sections is rendered by napoleon, the
    characters reStructuredText reads as markup escaped outside ``literals``; any other
    docstring is shown as it is written, in a literal block."""
    if not any(line.strip() for line in lines):
        return
    numpy_style = any(
        _SECTION.match(a.strip()) and set(b.strip()) == {"-"} for a, b in zip(lines, lines[1:])
    )
    if numpy_style:
        lines[:] = _one_name_per_attribute([_escaped(x) for x in lines])
        doc = NumpyDocstring(lines, _NUMPY, app, what, name, obj, options)
        lines[:] = doc.lines()
        return
    text = [line.replace("``", "") for line in lines]
    lines[:] = [".. code-block:: text", ""] + ["    " + line for line in text] + [""]


def setup(app):
    app.connect("autodoc-process-docstring", _docstring_as_text)
