"""Writes docs/settings.md, the settings reference, from the settings' own metadata (the text
`python main.py --show` prints): `python docs/make_settings.py`. tests/test_docs.py checks that
the page matches the code."""
import sys
from dataclasses import fields
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from keras_dqn.car_racing import PLUGIN as CAR  # noqa: E402
from keras_dqn.overrides import _shown  # noqa: E402
from keras_dqn.plugin import CORE  # noqa: E402

PAGE = ROOT / "docs" / "settings.md"
HEAD = """# Settings

[Back to the README](../README.md) · [Presets](presets.md)

Every setting a run has, generated from the settings' own metadata by
`python docs/make_settings.py` (the same text `python main.py --config NAME --show` prints, with
the values of that preset). Change one with `--set KEY=VALUE`; `none` sets an optional one to
None. A setting marked *fixed* shapes the saved network or what it is fed, so a resumed run keeps
its checkpoint's value.
"""


def allowed(meta):
    """The limits `--set` checks, as a reader would write them."""
    parts = ["0 \\| 1"] if meta["kind"] is bool else []
    if meta["choices"]:
        parts.append(" \\| ".join(_shown(c) for c in meta["choices"]))
    for key, sign in (("minimum", "≥"), ("above", ">"), ("maximum", "≤"), ("below", "<")):
        if meta[key] is not None:
            parts.append(f"{sign} {_shown(meta[key])}")
    if meta["optional"]:
        parts.append("or none")
    if meta["fixed"]:
        parts.append("*fixed*")
    return ", ".join(parts)


def table(config_class, only=None):
    defaults = config_class()
    rows = ["| setting | default | allowed | meaning |", "|---|---|---|---|"]
    for f in fields(config_class):
        if only is None or f.name in only:
            meaning = f.metadata["what"].replace("|", "\\|")
            rows.append(f"| `{f.name}` | `{_shown(getattr(defaults, f.name))}` | "
                        f"{allowed(f.metadata)} | {meaning} |")
    return "\n".join(rows)


def preset_lines(plugin):
    defaults = plugin.config_class()
    lines = []
    for name, config in plugin.presets.items():
        changed = [f"{f.name}={_shown(getattr(config, f.name))}" for f in fields(config)
                   if getattr(config, f.name) != getattr(defaults, f.name)]
        lines.append(f"- `{name}`: " + (", ".join(f"`{c}`" for c in changed) or "the defaults"))
    return "\n".join(lines)


def page():
    core_names = {f.name for f in fields(CORE.config_class)}
    car_own = [f.name for f in fields(CAR.config_class) if f.name not in core_names]
    car_changed = [f.name for f in fields(CAR.config_class) if f.name in core_names
                   and getattr(CAR.config_class(), f.name) != getattr(CORE.config_class(), f.name)]
    return "\n".join([
        HEAD,
        "## The core (the thesis's defaults)\n",
        table(CORE.config_class), "",
        "## CarRacing (report 003): its own settings\n",
        table(CAR.config_class, car_own), "",
        "### The core settings whose default the car report changes\n",
        table(CAR.config_class, car_changed), "",
        "## What each preset changes from its report's defaults\n",
        preset_lines(CORE), preset_lines(CAR), ""])


if __name__ == "__main__":
    PAGE.write_text(page(), encoding="utf-8", newline="\n")
    print(PAGE)
