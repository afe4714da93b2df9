"""The command line's view of the settings: `--set KEY=VALUE` parsed into a validated config,
the one-line error for an unknown name, and `--show`'s table."""
import difflib
from dataclasses import fields

from keras_dqn.errors import UserError


def _parse_value(name, kind, optional, text):
    if optional and text.lower() in ("none", "null"):
        return None
    try:
        if kind is bool:
            lowered = text.lower()
            if lowered in ("1", "true", "yes", "on"):
                return True
            if lowered in ("0", "false", "no", "off"):
                return False
            raise ValueError
        if kind is tuple:
            return tuple(int(part) for part in text.split(",") if part.strip())
        if kind is int:
            return int(float(text)) if float(text).is_integer() else int(text)
        return kind(text)
    except ValueError:
        expected = kind.__name__ + (" or none" if optional else "")
        raise UserError(f"--set {name}={text}: expected {expected}") from None


def unknown_setting(flag, name, known):
    """The one-line error for a setting name that does not exist, with the closest names."""
    close = difflib.get_close_matches(name, list(known), n=3, cutoff=0.6)
    hint = f"; did you mean {', '.join(close)}?" if close else ""
    return UserError(f"{flag} {name}: unknown setting{hint} (`--config PRESET --show` "
                     f"lists every setting)")


def apply_overrides(config, assignments):
    """`assignments` is a list of 'key=value' strings from --set."""
    known = {f.name: f.metadata for f in fields(config)}
    changes = {}
    for item in assignments:
        name, sep, text = item.partition("=")
        if not sep:
            raise UserError(f"--set {item}: write KEY=VALUE, for example --set learning_rate=0.001")
        if name not in known:
            raise unknown_setting("--set", name, known)
        changes[name] = _parse_value(name, known[name]["kind"], known[name]["optional"], text)
    return config.replace(**changes).validate()


def show(config, title):
    """Every setting of `config`, its value and what it means, one a line; `*` marks a value
    that differs from its plug-in's defaults."""
    defaults = type(config)()
    rows = [(f.name, _shown(getattr(config, f.name)), f.metadata["what"],
             getattr(config, f.name) != getattr(defaults, f.name)) for f in fields(config)]
    width = max(len(name) for name, *_ in rows)
    value_width = min(24, max(len(value) for _, value, *_ in rows))
    lines = [f"{title}: every setting (change one with --set KEY=VALUE; * differs from the "
             f"defaults)"]
    lines += [f"{'*' if changed else ' '} {name:<{width}}  {value:<{value_width}}  {what}"
              for name, value, what, changed in rows]
    return "\n".join(lines)


def _shown(value):
    """A value as --set takes it."""
    if value is None:
        return "none"
    if isinstance(value, bool):
        return str(int(value))
    if isinstance(value, tuple):
        return ",".join(map(str, value))
    return repr(value) if isinstance(value, float) else str(value)

