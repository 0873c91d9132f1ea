"""Console output shared by the commands: rich for people, one JSON line at the end for scripts."""

from __future__ import annotations

import json
import sys

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

# People read stderr's progress and tables; stdout's last line stays machine-readable JSON where asked for.
# Off a terminal (CI logs, pipes) rich would wrap at 80 columns and cut the metrics table's headers.
console = Console(stderr=True, width=None if sys.stderr.isatty() else 140)


def print_json_line(payload: dict[str, object]) -> None:
    """Benchmarks and --json end with exactly one JSON object on the last line of stdout."""
    sys.stdout.write(json.dumps(payload, separators=(",", ":")) + "\n")
    sys.stdout.flush()


def progress() -> Progress:
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[status]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console,
    )
