"""The exceptions main turns into one line on stderr: a user mistake (exit 2) and a training
fault (exit 1)."""


class UserError(Exception):
    """Bad input: a wrong id, path, value or file. The message says what to do."""


class TrainingError(Exception):
    """Training cannot go on (a non-finite loss or Q-value); the last good checkpoint is kept."""


class SecondInterrupt(KeyboardInterrupt):
    """A second Ctrl-C while the first one's checkpoint and stop are under way: stop at once."""
