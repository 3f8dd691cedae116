"""What an import or export did: the scenes written and every problem, as ``file:line: what``."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path


@dataclass(frozen=True)
class Problem:
    """Something wrong in a source file. ``line`` is 1-based; 0 means the file as a whole."""

    path: Path
    line: int
    message: str

    def __str__(self) -> str:
        return f"{self.path}:{self.line}: {self.message}"


@dataclass
class ImportReport:
    """Scenes written, problems (each skipped a file or a line of one) and warnings (imported,
    but worth knowing: a frame without a table plane, a box clipped to the image)."""

    written: list[str] = field(default_factory=list)
    problems: list[Problem] = field(default_factory=list)
    warnings: list[Problem] = field(default_factory=list)

    def problem(self, path: Path | str, line: int, message: str) -> None:
        self.problems.append(Problem(Path(path), line, message))

    def warn(self, path: Path | str, line: int, message: str) -> None:
        self.warnings.append(Problem(Path(path), line, message))

    @property
    def exit_code(self) -> int:
        """0 when everything was converted, 1 when something was skipped."""
        return 1 if self.problems else 0

    def lines(self) -> list[str]:
        return [str(p) for p in self.problems] + [f"{w} (warning)" for w in self.warnings]

    def summary(self, verb: str = "imported") -> str:
        return (f"{len(self.written)} scene(s) {verb}, {len(self.problems)} problem(s) skipped, "
                f"{len(self.warnings)} warning(s)")
