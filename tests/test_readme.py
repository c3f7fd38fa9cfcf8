"""What the README states about the package stays true: its figure is what ``mlvjax demo``
draws by default, the versions it names are the ones CI installs, and its command table and
config list are the CLI's own."""

import re
import tomllib
from pathlib import Path

from helpers import lowest_pins

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def test_the_readme_figure_was_drawn_by_the_demo_as_it_runs_today():
    """The picture the README shows records the configuration that drew it (the PNG's
    Description entry, as ``mlvjax demo`` writes it): it must be the demo's default run, so
    that a change of the demo's setup fails here until the figure is drawn again
    (``mlvjax demo --out out/demo && cp out/demo/fig7.png docs/fig7.png``)."""
    from PIL import Image

    from mlvjax.app import cli, config

    (image,) = re.findall(r"!\[[^\]]*\]\(([^)\s]+)\)", README)
    drawn = Image.open(ROOT / image).info.get("Description")
    assert drawn is not None, f"{image} does not say which configuration drew it"
    job = cli.demo_job(cli.build_parser().parse_args(["demo"]))
    assert config.parse(config.RunConfig, tomllib.loads(drawn), image) == job.config
    assert f"t = {job.config.solve.t1:g}" in README  # the run the README describes


def test_the_readme_names_the_versions_ci_installs():
    pins = lowest_pins()
    stated = re.search(r"lowest\s+supported versions \(([^)]*)", README)
    assert stated is not None
    for name, version in re.findall(r"(\w+) (\d[\d.]*\d)", stated.group(1)):
        pin = pins[name.lower()]
        assert pin == version or pin == version + ".0", (name, version, pin)


def test_the_command_table_and_config_list_are_the_clis():
    from mlvjax.app import cli

    sub = next(a for a in cli.build_parser()._actions if a.dest == "command")
    table = re.findall(r"^\| `mlvjax (\w+)", README, re.M)
    assert sorted(table) == sorted(sub.choices)
    shown = re.search(r"`experiments/configs/`\s*\(([^)]*)\)", README)
    assert shown is not None
    listed = re.findall(r"`(\w+\.toml)`", shown.group(1))
    shipped = sorted(p.name for p in (ROOT / "experiments" / "configs").glob("*.toml"))
    assert sorted(listed) == shipped
