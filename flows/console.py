"""Everything the command line prints goes through here.

rich reads `[...]` in a printed string as markup: a show named `[show]` printed as part of a
message vanished, a branch name like `estimate_poses[ep-1]` lost its video, and a table called
`"[/]"` crashed the CLI with a MarkupError. Here, our own styling is given as a style, never
as markup, and every value (names, paths, error and state messages, table cells) is plain text.
"""

from __future__ import annotations

from rich.console import Console, RenderableType
from rich.table import Table
from rich.text import Text

out = Console(highlight=False, soft_wrap=True)
err = Console(stderr=True, highlight=False, soft_wrap=True)


def text(*parts: str | tuple[str, str]) -> Text:
    """Plain text, parts given as `(text, style)` styled: no markup is interpreted."""
    return Text.assemble(*((str(p[0]), p[1]) if isinstance(p, tuple) else str(p) for p in parts))


def say(*parts: str | tuple[str, str]) -> None:
    """One line on stdout."""
    out.print(text(*parts))


def note(*parts: str | tuple[str, str]) -> None:
    """One line on stderr (progress and remarks that are not the command's output)."""
    err.print(text(*parts))


def error(message: object) -> None:
    """`error: <message>` on stderr."""
    err.print(text(("error: ", "bold red"), str(message)))


def table(title: str, columns: list[tuple[str, dict]]) -> Table:
    """A rich table whose title and headers are plain text (fill it with `add_row`)."""
    view = Table(title=Text(title) if title else None)
    for name, options in columns:
        view.add_column(Text(name), **options)
    return view


def add_row(view: Table, *cells: object) -> None:
    """A row of plain-text cells."""
    view.add_row(*(Text(str(c)) for c in cells))


def show(renderable: RenderableType) -> None:
    """A renderable built with the helpers above (tables) on stdout."""
    out.print(renderable)
