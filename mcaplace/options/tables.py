"""The documentation's option tables (docs/commands.md, between the BEGIN and END markers), made from the
declarations: `python -m mcaplace.options docs/commands.md` writes them, a test checks them."""

from __future__ import annotations

from mcaplace.options.kinds import BOOL, cli_name, declared, on_command_line, show
from mcaplace.options.stages import STAGE_OPTIONS


def markdown(cls) -> str:
    rows = ["| option | manifest | default | what it does |", "|---|---|---|---|"]
    for f in declared(cls):
        m = f.metadata
        if not on_command_line(f):
            continue
        kind = m["kind"]
        name = cli_name(f)
        if kind is not BOOL:
            name += " " + ("|".join(m["choices"]) if m["choices"] else (m["metavar"] or kind.metavar))
        default = "-" if f.default is None else show(f.default)
        name, text = name.replace("|", "\\|"), m["help"].replace("|", "\\|")  # table cells
        rows.append(f"| `{name}` | {'`' + f.name + '`' if m['manifest'] else '-'} | {default} | {text} |")
    return "\n".join(rows)


BEGIN, END = "<!-- options:begin -->\n", "<!-- options:end -->"


def option_tables() -> str:
    """The option tables, one per stage (docs/commands.md, between the BEGIN and END markers)."""
    parts = []
    for stage, cls in STAGE_OPTIONS.items():
        parts += [f"**{stage}**", "", markdown(cls), ""]
    return "\n".join(parts).rstrip() + "\n"


def write_tables(path: str) -> None:
    """Replace the tables between the markers of the Markdown file at `path`."""
    text = open(path, encoding="utf-8").read()
    head, rest = text.split(BEGIN, 1)
    tail = rest.split(END, 1)[1]
    with open(path, "w", encoding="utf-8") as f:
        f.write(head + BEGIN + option_tables() + END + tail)
