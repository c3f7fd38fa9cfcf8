"""The docs number figures and equations as the published article does: the table in
docs/paper.md is checked against the LaTeX source (figure environments in order; every
numbered display line in order, ``\\notag`` lines not counted)."""

import inspect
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


CONFIGS = ROOT / "experiments" / "configs"
# the configuration each shipped example is read as, by the command it is written for
SHIPPED = {
    "simulate": "RunConfig",
    "animate": "RunConfig",
    "basin": "ScanConfig",
    "optimize": "OptimizeConfig",
    "steer": "OptimizeConfig",
}


def _config_class(data: dict) -> str:
    """The command a TOML document is for, by its tables."""
    if {"scan", "classify", "tangents"} & set(data):
        return "ScanConfig"
    if {"motor", "waveform", "objective", "optimizer"} & set(data):
        return "OptimizeConfig"
    return "RunConfig"


def _toml_blocks():
    for page in sorted((ROOT / "docs").glob("*.md")) + [ROOT / "README.md"]:
        for block in re.findall(r"```toml\n(.*?)```", page.read_text(), re.S):
            yield pytest.param(page, block, id=page.name)


def test_every_shipped_config_is_read_as_its_command():
    assert sorted(p.stem for p in CONFIGS.glob("*.toml")) == sorted(SHIPPED)


@pytest.mark.parametrize("page, block", list(_toml_blocks()))
def test_every_toml_block_in_the_docs_is_a_shipped_config(page, block):
    """A TOML block in the docs parses verbatim (an empty table is the defaults) and is one
    of the shipped configs, which the slow test below runs."""
    import tomllib

    from mlvjax.app import config

    data = tomllib.loads(block)
    kind = _config_class(data)
    shown = config.parse(getattr(config, kind), data, page.name)
    shipped = [
        config.load(getattr(config, SHIPPED[p.stem]), p)
        for p in sorted(CONFIGS.glob("*.toml"))
        if SHIPPED[p.stem] == kind
    ]
    assert shown in shipped


def test_shipped_configs_parse():
    from mlvjax.app import config

    for path in sorted(CONFIGS.glob("*.toml")):
        config.load(getattr(config, SHIPPED[path.stem]), path)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(set(SHIPPED) - {"steer"}))  # steer: test_steering
def test_shipped_config_runs(name, tmp_path, monkeypatch):
    """Each shipped config runs as its command, on a short horizon or budget."""
    from mlvjax.app import cli, config

    monkeypatch.setenv("MLVJAX_CACHE_DIR", "")
    path, out = CONFIGS / f"{name}.toml", str(tmp_path / "out")
    if name == "simulate":
        args = ["simulate", "--config", str(path), "--t1", "5", "--n-save", "11"]
    elif name == "animate":
        args = ["animate", "--config", str(path), "--t1", "5", "--duration", "1", "--fps", "4"]
    elif name == "basin":
        cfg = config.load(config.ScanConfig, path)
        small = cfg.model_copy(update={"scan": cfg.scan.model_copy(update={"shape": [3, 3]})})
        path = tmp_path / "basin.toml"
        path.write_text(config.to_toml(small))
        args = ["basin", "--config", str(path), "--quiet"]
    else:
        args = ["optimize", "--config", str(path), "--steps", "2", "--quiet"]
    assert cli.main(args + ["--out", out]) == 0
    config.load(getattr(config, SHIPPED[name]), tmp_path / "out" / "config.toml")


def _numpy_sections(doc: str) -> dict[str, list[str]]:
    """The names each numpy-style section (Parameters, Attributes, Returns) of a docstring
    lists: its unindented lines, ``a, b : type`` read as a and b."""
    lines, sections = inspect.cleandoc(doc).splitlines(), {}
    for i, (head, rule) in enumerate(zip(lines, lines[1:])):
        if head in ("Parameters", "Attributes", "Returns") and set(rule) == {"-"}:
            body = []
            for line in lines[i + 2 :]:
                if line and not line[0].isspace():
                    if line.startswith(("Parameters", "Attributes", "Returns")):
                        break
                    body += [name.strip(" *") for name in line.split(" : ")[0].split(",")]
            sections[head] = body
    return sections


# the namespaces the API reference documents (docs/api/*.md): __all__, or automodule's
# choice (the public names the module defines), or the members a page names
API = {m: None for m in ["mlvjax", "mlvjax.model", "mlvjax.solve", "mlvjax.theory"]}
API |= {m: None for m in ["mlvjax.theory.asymptotics", "mlvjax.design", "mlvjax.scan"]}
API |= {"mlvjax.app.animation": ["animate"], "mlvjax.app.schematic": ["draw_schematic"]}


def _documented_api():
    import enum
    import importlib

    seen = set()
    for module, names in API.items():
        namespace = importlib.import_module(module)
        public = [n for n, o in vars(namespace).items() if getattr(o, "__module__", 0) == module]
        names = names or getattr(namespace, "__all__", [n for n in public if n[0] != "_"])
        for name in names:
            obj = getattr(namespace, name)
            if id(obj) in seen or not callable(obj):
                continue
            seen.add(id(obj))
            if not (isinstance(obj, type) and issubclass(obj, (Exception, enum.Enum))):
                yield pytest.param(obj, id=f"{module}.{name}")


@pytest.mark.parametrize("obj", list(_documented_api()))
def test_every_public_callable_documents_its_parameters_and_returns(obj):
    """numpy-style sections (rendered by napoleon on the site, docs/conf.py): every
    argument a call takes is listed under Parameters (for a class, Parameters or
    Attributes), and a function that returns a value has a Returns section."""
    sections = _numpy_sections(inspect.getdoc(obj) or "")
    signature = inspect.signature(obj)
    takes = [
        p.name
        for p in signature.parameters.values()
        if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD) and p.name != "self"
    ]
    listed = sections.get("Parameters", []) + sections.get("Attributes", [])
    assert [p for p in takes if p not in listed] == []
    known = set(signature.parameters) | set(getattr(obj, "__dataclass_fields__", ()))
    assert set(listed) <= known
    if not isinstance(obj, type) and signature.return_annotation not in (None, "None"):
        assert sections.get("Returns"), "no Returns section"
