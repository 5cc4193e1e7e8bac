"""The trainer's exceptions. Each message says what was wrong and what is accepted."""


class OverseerError(Exception):
    """Base class for every error the trainer raises on misuse."""


class UnknownChoiceError(OverseerError, ValueError):
    """A name (env, condition, ...) that is not one of the accepted choices."""

    def __init__(self, kind: str, value: str, choices: list[str]) -> None:
        self.kind, self.value, self.choices = kind, value, choices
        super().__init__(f"unknown {kind} {value!r}; choose one of: {', '.join(choices)}")


class ReplayMismatchError(OverseerError):
    """A resumed run proposed something other than what its stored decision log says."""


class EnvRefusedError(OverseerError, ValueError):
    """An env the pipeline cannot run: not buildable, not discrete-action, no catastrophe signal."""


EXIT_USAGE = 2
"""The exit status of a command used wrongly (argparse's own), for every `overseer` command."""
