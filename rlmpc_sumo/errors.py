"""The project's error types: every failure a user can cause or meet ends as one of these."""


class RlmpcError(Exception):
    """Base class: the CLI prints the message (no traceback) and exits non-zero."""


class ScenarioError(RlmpcError):
    """A scenario spec is missing, malformed or contradictory."""


class SimulationError(RlmpcError):
    """SUMO failed or disagreed with the Python model (names scenario and step)."""


class ControllerError(RlmpcError):
    """A controller was asked for something it cannot do (bad action, unsupported scenario)."""


class CheckpointError(RlmpcError):
    """A checkpoint file is missing, corrupt or does not match the configuration."""


class ConfigError(RlmpcError):
    """A configuration value or command-line option is invalid."""


def announce(message: str) -> None:
    """One line on stderr for a setting that differs from what the user may expect (an
    override, a substituted action): never silent, never an error."""
    import sys

    print(f"note: {message}", file=sys.stderr, flush=True)
