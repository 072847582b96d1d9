"""Sphinx configuration of the lbcs-drake documentation.

Build it with ``python -m sphinx -W -b html docs build/docs`` (``pip install -e '.[docs]'``).
The guide is MyST Markdown, the API reference is generated from the docstrings (autodoc and
autosummary, Google style through napoleon), and the notebooks of ``notebooks/`` are executed
at build time in their short mode and rendered with their outputs (myst-nb).
"""

from __future__ import annotations

import os
import re
import sys
from pathlib import Path

import yaml
from docutils import nodes
from docutils.parsers.rst import Directive
from docutils.parsers.rst.tableparser import SimpleTableParser, TableMarkupError
from docutils.statemachine import StringList

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

# The notebooks' short mode (tests/test_notebooks.py runs them the same way): a few seconds of
# simulated time instead of whole runs, so the build stays within minutes.
os.environ["LBCS_SHORT_RUN"] = "1"
# The notebooks draw with the kernel's inline backend; a backend forced from outside (Agg, as
# on a headless machine) would leave their figures out of the pages.
os.environ.pop("MPLBACKEND", None)
# The kernel is the installed "python3" kernelspec, whose command is `python` on PATH: put
# this interpreter's folder first, so the notebooks run where lbcs_drake is installed even when
# the virtual environment is not activated.
os.environ["PATH"] = os.pathsep.join([str(Path(sys.executable).parent), os.environ["PATH"]])

import lbcs_drake  # noqa: E402  (after the path and the environment above)

project = "lbcs-drake"
author = "the lbcs-drake authors"
copyright = "the lbcs-drake authors"
release = version = lbcs_drake.__version__

extensions = [
    "myst_nb",  # MyST Markdown pages and notebooks (includes myst_parser)
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
]

templates_path = ["_templates"]
# figures/summary.md is the gallery's table, written for the README, not a page of its own.
exclude_patterns = ["_build", "**/.ipynb_checkpoints", "figures/summary.md"]
html_theme = "furo"
html_title = "lbcs-drake"
# The figures are linked from the pages where they are (docs/figures, docs/sweeps/*/).
html_static_path: list[str] = []

# MyST: `#anchor` links to headings of the guide and of the existing pages (up to ###).
myst_heading_anchors = 3
myst_enable_extensions = ["colon_fence", "deflist", "dollarmath"]

# myst-nb: execute every notebook at each build (they are committed without outputs), with a
# generous limit per cell: a cold start compiles the kernel once (tens of seconds).
nb_execution_mode = "force"
nb_execution_timeout = 900
nb_execution_raise_on_error = True
nb_execution_show_tb = True
nb_merge_streams = True

# The API reference: one page per module, recursively over the subpackages (api/index.md).
autosummary_generate = True
autosummary_ignore_module_all = True  # the subpackages are not in __all__
autodoc_default_options = {"members": True, "show-inheritance": True}
autodoc_member_order = "bysource"
autodoc_typehints = "description"
napoleon_google_docstring = True
napoleon_numpy_docstring = False
napoleon_use_rtype = False
napoleon_attr_annotations = True
# "Attributes:" sections as fields of the class's entry, not as attribute entries of their own:
# autodoc documents a NamedTuple's or a documented attribute's member as well, and two entries
# of one object are a duplicate-description warning.
napoleon_use_ivar = True

# No warning category is suppressed: what the docstrings need (the bars below, the
# pydrake_system blocks, tables docutils cannot parse, NamedTuple fields) is handled instead, so
# that -W fails on every real problem, in a new docstring as in a page.
suppress_warnings: list[str] = []

# -- docstrings written for readers -------------------------------------------------------------
#
# The docstrings write |v|, |f(x*)|, |θi − θi−1| as a reader does; to RST, "|v|" is a
# substitution reference and the build fails on "undefined substitution". The docstrings are
# not changed for Sphinx: before a docstring is parsed, every "|" outside inline literals,
# roles, literal blocks, doctests and directive bodies is escaped as "\|", which renders as
# "|". In the rows of a simple table a backslash would push the next column out of its place
# (docutils: "Text in column margin"), so there the bar becomes "∣" (U+2223), which looks the
# same and is no markup.

_LITERAL = re.compile(r"(``.+?``|:[\w:.+-]+:`[^`]*`|`[^`]*`_?)")
_TABLE_BORDER = re.compile(r"^\s*=+(\s+=+)+\s*$")


def _escape_bars(line: str, replacement: str = r"\|") -> str:
    parts = _LITERAL.split(line)
    for i in range(0, len(parts), 2):  # the even parts lie outside the literals
        parts[i] = re.sub(r"(?<!\\)\|", lambda _: replacement, parts[i])
    return "".join(parts)


def _indent(line: str) -> int:
    return len(line) - len(line.lstrip())


def _tables_as_text(lines: list[str]) -> list[str]:
    """The simple tables docutils cannot parse (a cell wider than its column), as literal
    blocks: the table as its author drew it, rather than an error."""
    out, i = [], 0
    while i < len(lines):
        if not _TABLE_BORDER.match(lines[i]):
            out.append(lines[i])
            i += 1
            continue
        end = i + 1  # the last border: the one followed by a blank line or nothing
        while end < len(lines) and not (
            _TABLE_BORDER.match(lines[end])
            and (end + 1 == len(lines) or not lines[end + 1].strip())
        ):
            end += 1
        table = lines[i:end + 1]
        indent = _indent(table[0])
        try:
            SimpleTableParser().parse(StringList([t[indent:] for t in table]))
            out.extend(table)
        except TableMarkupError:
            out.extend(["", " " * indent + "::", ""] + ["    " + t for t in table] + [""])
        i = end + 1
    return out


def escape_docstring(app, what, name, obj, options, lines: list[str]) -> None:
    """autodoc-process-docstring: escape "|" outside code, in place."""
    lines[:] = _tables_as_text(lines)
    literal_indent = None  # the indent of the paragraph that opened a literal block
    in_table = False  # between a simple table's first border and its last
    for i, line in enumerate(lines):
        if literal_indent is not None:
            if not line.strip() or _indent(line) > literal_indent:
                continue
            literal_indent = None
        stripped = line.strip()
        if _TABLE_BORDER.match(line):  # the last border is followed by a blank line or nothing
            in_table = not in_table or (i + 1 < len(lines) and bool(lines[i + 1].strip()))
            continue
        if stripped.startswith((">>>", "...")):
            continue
        if stripped.startswith(".. ") and "::" in stripped:  # a directive's body is its own
            literal_indent = _indent(line)
            continue
        lines[i] = _escape_bars(line, "\u2223" if in_table else r"\|")
        if stripped.endswith("::"):
            literal_indent = _indent(line)


# -- the pydrake_system block --------------------------------------------------------------------
#
# Drake's docstrings list a system's ports in a ``.. pydrake_system::`` block (YAML: name,
# input_ports, output_ports), which Drake's own documentation draws as a box with its ports.
# The same is done here, as a text drawing.


class PydrakeSystem(Directive):
    has_content = True

    def run(self):
        spec = yaml.safe_load("\n".join(self.content)) or {}
        name = str(spec.get("name", "System"))
        inputs = [str(p) for p in spec.get("input_ports") or []]
        outputs = [str(p) for p in spec.get("output_ports") or []]
        rows = max(len(inputs), len(outputs), 1)
        left = max((len(p) for p in inputs), default=0)
        width = len(name) + 2
        lines = [" " * (left + 5) + "┌" + "─" * width + "┐"]
        for k in range(rows):
            i = inputs[k] if k < len(inputs) else ""
            o = outputs[k] if k < len(outputs) else ""
            middle = f" {name} " if k == (rows - 1) // 2 else " " * width
            lines.append(f"{i:>{left}} {'───►' if i else '    '}│{middle}│"
                         f"{'───► ' + o if o else ''}")
        lines.append(" " * (left + 5) + "└" + "─" * width + "┘")
        text = "\n".join(lines)
        return [nodes.literal_block(text, text, classes=["pydrake-system"])]


def skip_namedtuple_aliases(app, what, name, obj, skip, options):
    """autodoc-skip-member: a NamedTuple's fields are described in its "Attributes:" section;
    their own entries would only say "Alias for field number k"."""
    if (getattr(obj, "__doc__", None) or "").startswith("Alias for field number"):
        return True
    return None


def setup(app):
    app.connect("autodoc-process-docstring", escape_docstring)
    app.connect("autodoc-skip-member", skip_namedtuple_aliases)
    app.add_directive("pydrake_system", PydrakeSystem)
