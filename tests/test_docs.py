"""The docs number figures and equations as the published article does: the table in
docs/paper.md is checked against the LaTeX source (figure environments in order; every
numbered display line in order, ``\\notag`` lines not counted)."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAPER = sorted((ROOT.parent / "shared" / "paper").glob("*.tex"))
NUMBERED = ("equation", "gather", "align", "multline")


def _numbering(tex: str):
    """([figure labels in order], [labels of numbered lines in order, None where unlabelled])."""
    tex = re.sub(r"(?<!\\)%.*", "", tex)
    token = re.compile(
        r"\\begin\{(\w+\*?)\}|\\end\{(\w+\*?)\}|\\\\|\\label\{([^}]*)\}|\\notag|\\nonumber"
    )
    stack, figures, lines, line = [], [], [], None
    for m in token.finditer(tex):
        begin, end, label = m.groups()
        outer = not any(s in NUMBERED for s in stack)
        if begin:
            if begin in NUMBERED and outer:
                line = {"label": None, "numbered": True}
            if begin.startswith("figure"):
                figures.append(None)
            stack.append(begin)
        elif end:
            stack.pop()
            if end in NUMBERED and not any(s in NUMBERED for s in stack):
                lines.append(line)
                line = None
        elif label is not None:
            if line is not None:
                line["label"] = label
            elif any(s.startswith("figure") for s in stack):
                figures[-1] = label
        elif m.group(0) == "\\\\":
            if line is not None and stack[-1] in NUMBERED:  # a new line of the display
                lines.append(line)
                line = {"label": None, "numbered": True}
        elif line is not None:
            line["numbered"] = False
    return figures, [x["label"] for x in lines if x["numbered"]]


@pytest.mark.skipif(
    not PAPER, reason="the paper's LaTeX source (shared/paper) is not beside the checkout"
)
def test_numbering_table_matches_the_latex_source():
    figures, equations = _numbering(PAPER[0].read_text())
    table = (ROOT / "docs" / "paper.md").read_text()
    fig_rows = re.findall(r"^\| Fig\. (\d+) \| `([^`]+)` \|", table, flags=re.M)
    eq_rows = re.findall(r"^\| \((\d+)\) \| (?:`([^`]+)`|\(none\)) \|", table, flags=re.M)
    assert [(int(n), lab) for n, lab in fig_rows] == list(enumerate(figures, start=1))
    assert [(int(n), lab or None) for n, lab in eq_rows] == list(enumerate(equations, start=1))
