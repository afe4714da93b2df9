"""Reading what version 0.1 wrote: checkpoints of formats 1 and 2 held every setting of every
report in one flat Config, with -1/0 where a setting was not set. `upgrade_settings` gives
their settings JSON as this version writes it; `checkpoint.py` calls it on every load."""
import json

from keras_dqn.errors import UserError

_LEGACY_UNSET = {"seed": -1, "crop_top": -1, "crop_bottom": -1, "gradient_steps": -1,
                 "eval_episodes": 0, "eval_frames": 0, "max_steps": 0, "lr_decay_steps": 0}


def upgrade_settings(text, plugin_fields=dict):
    """A version-0.1 settings JSON as this version writes it: the report named, unset values
    None. `report_fields()` gives {report: {setting: its version-0.1 default}} for the settings
    that are a report package's now (`Report.legacy_fields`); it is called only for a core
    checkpoint of version 0.1, which must have left them at those defaults."""
    data = json.loads(text)
    if "report" in data:
        return text
    for name, unset in _LEGACY_UNSET.items():
        if data.get(name) == unset:
            data[name] = None
    data["report"] = "car_racing" if data.pop("env_adapter", "gym") == "car_racing" else "core"
    if data["report"] == "core":
        for plugin, defaults in plugin_fields().items():
            for name, default in defaults.items():
                if name in data and data.pop(name) != default:
                    raise UserError(f"setting {name} is the {plugin} report's now; this core "
                                    f"checkpoint changed it, so it cannot be resumed as it was")
    return json.dumps(data)
