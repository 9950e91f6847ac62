"""Exception classes of the bringup, so the CLI can tell a bad graph from a failed run."""


class BringupError(Exception):
    """Base class of every error delfly_bringup raises on purpose (graphs, launcher, the
    delfly command, the view, the experiments)."""


class GraphError(BringupError):
    """A graph file cannot be used: each problem found is one line of `problems`."""

    def __init__(self, source: str, problems: list[str]) -> None:
        self.source = source
        self.problems = list(problems)
        lines = '\n'.join(f'  - {problem}' for problem in self.problems)
        super().__init__(f'{source}: invalid graph ({len(self.problems)} problem(s)):\n{lines}')


class PackageNotFoundError(BringupError):
    """A package is not in any prefix of AMENT_PREFIX_PATH."""


class ExecutableNotFoundError(BringupError):
    """A package has no executable of that name in lib/<package>/."""


class SubstitutionError(BringupError):
    """A `$(...)` substitution is unknown or cannot be resolved."""
