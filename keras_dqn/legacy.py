"""Reading what version 0.1 wrote: checkpoints of formats 1 and 2 held every setting of every
report in one flat Config, with -1/0 where a setting was not set. `upgrade_settings` gives
their settings JSON as this version writes it; `checkpoint.py` calls it on every load."""
import json

from keras_dqn.errors import UserError

_LEGACY_UNSET = {"seed": -1, "crop_top": -1, "crop_bottom": -1, "gradient_steps": -1,
                 "eval_episodes": 0, "eval_frames": 0, "max_steps": 0, "lr_decay_steps": 0}


# The settings that were the car report's in 0.1's flat Config, with their 0.1 defaults: a core
# run of 0.1 that left them so is read as core (they are car_racing/settings.py's now). Kept here,
# a record of what 0.1 wrote, so that a core checkpoint loads with no plug-in imported.
_VERSION_0_1_CAR_FIELDS = {
    "car_actions": 5, "gas_weight": 15.0, "exploration": "uniform", "best_by": "eval",
    "dropout": 0.0, "max_negative_rewards": 0, "early_stop_grace": 0,
    "early_stop_terminal": True, "early_stop_in_eval": False, "reward_increment": 0.0,
    "reward_increment_on": "positive"}


def upgrade_settings(text):
    """A version-0.1 settings JSON as this version writes it: the plug-in named (under the key
    `report`), unset values None. A core run that changed a setting only the car report has now
    cannot be read as core."""
    data = json.loads(text)
    if "report" in data:
        return text
    for name, unset in _LEGACY_UNSET.items():
        if data.get(name) == unset:
            data[name] = None
    data["report"] = "car_racing" if data.pop("env_adapter", "gym") == "car_racing" else "core"
    if data["report"] == "core":
        for name, default in _VERSION_0_1_CAR_FIELDS.items():
            if name in data and data.pop(name) != default:
                raise UserError(f"setting {name} is the car_racing report's now; this core "
                                f"checkpoint changed it, so it cannot be resumed as it was")
    return json.dumps(data)
