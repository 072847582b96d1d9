"""Renders the system diagram of a scenario (``Diagram.GetGraphvizString``) to .dot and .svg.

``diagrams/`` holds the rendered diagrams of the paper's scenarios; a test rebuilds the .dot
text from :func:`lbcs_drake.systems.builders.build_diagram` and compares, so the committed files are
the ones the code builds. Drake names each block in the Graphviz text by its system id, a
process-wide counter (``s1``, ``cluster8diagram``, ...); :func:`graphviz_text` renumbers the
ids 1, 2, ... in creation order, so the text does not depend on how many systems the process
built before, and sorts the edges, which Drake writes in an order that changes from run to run.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

#: Where ``lbcs-drake diagram`` writes by default: the repository's diagrams/ folder.
DEFAULT_DIAGRAM_DIR = Path(__file__).resolve().parents[2] / "diagrams"

# A system id in Drake's Graphviz text: `digraph _8`, `cluster8diagram`, `clusters8out`, `s8`.
_ID = re.compile(r"\b(digraph _|clusters|cluster|s)(\d+)")


# Where an id is defined: the root graph, a (nested) diagram's cluster, a leaf's node.
_DEFINED_ID = re.compile(r"^(?:digraph _|subgraph cluster|s)(\d+)(?:diagram)? [\[{]", re.MULTILINE)


def graphviz_text(diagram) -> str:
    """``diagram.GetGraphvizString()``, deterministic: ids renumbered 1, 2, ..., edges sorted.

    The ids are those the text defines (pydrake does not bind ``get_system_id``); ids grow
    with creation, so sorting them keeps the order. In a fresh process that built only this
    diagram the ids are 1, 2, ... already. Edges are sorted (:func:`_sorted_edges`).
    """
    text = diagram.GetGraphvizString()
    defined = sorted({int(i) for i in _DEFINED_ID.findall(text)})
    renumber = {old: new for new, old in enumerate(defined, start=1)}

    def replace(match: re.Match) -> str:
        old = int(match.group(2))
        return match.group(1) + str(renumber.get(old, old))

    return _sorted_edges(_ID.sub(replace, text))


def _sorted_edges(text: str) -> str:
    """The text with each run of consecutive edge lines (``a -> b``) sorted.

    Drake writes the edges in the order of a map keyed by addresses, which changes from run
    to run; the graph is the same whatever their order.
    """
    lines, run = [], []
    for line in text.splitlines():
        if " -> " in line:
            run.append(line)
            continue
        lines += sorted(run) + [line]
        run = []
    lines += sorted(run)
    return "\n".join(lines) + "\n"


def scenario_graphviz(scenario) -> str:
    """The normalised Graphviz text of the default diagram of a scenario."""
    from lbcs_drake.systems.builders import build_diagram

    diagram, _ = build_diagram(scenario)
    return graphviz_text(diagram)


def _dot() -> str:
    """The path of Graphviz's ``dot`` program; RuntimeError if it is not installed."""
    dot = shutil.which("dot")
    if dot is None:
        raise RuntimeError("the Graphviz 'dot' program is not installed (apt-get install graphviz)")
    return dot


def render_svg(dot_path: Path, svg_path: Path) -> None:
    """Renders a .dot file to SVG with the Graphviz ``dot`` program.

    Raises:
        RuntimeError: ``dot`` is not installed (``apt-get install graphviz``) or failed.
    """
    dot = _dot()
    done = subprocess.run(
        [dot, "-Tsvg", str(dot_path), "-o", str(svg_path)],
        capture_output=True,
        text=True,
        check=False,
    )
    if done.returncode != 0:
        raise RuntimeError(f"dot failed on {dot_path}: {done.stderr.strip()}")


def write_diagram(scenario, name: str, output_dir=None, svg: bool = True) -> list[Path]:
    """Writes ``<name>.dot`` (and ``<name>.svg``) of the scenario's diagram.

    Args:
        scenario: a ``config.Scenario``.
        name: the scenario's name, used as the file stem.
        output_dir: the directory to write into; default :data:`DEFAULT_DIAGRAM_DIR`.
        svg: also render the SVG with ``dot``.

    Returns:
        The paths written.
    """
    out = DEFAULT_DIAGRAM_DIR if output_dir is None else Path(output_dir)
    out.mkdir(parents=True, exist_ok=True)
    dot_path = out / f"{name}.dot"
    dot_path.write_text(scenario_graphviz(scenario), encoding="utf-8")
    paths = [dot_path]
    if svg:
        svg_path = out / f"{name}.svg"
        render_svg(dot_path, svg_path)
        paths.append(svg_path)
    return paths


def svg_text(diagram) -> str:
    """The diagram drawn as SVG text by Graphviz ``dot``, e.g. for ``IPython.display.SVG``.

    Raises:
        RuntimeError: ``dot`` is not installed (``apt-get install graphviz``) or failed.
    """
    dot = _dot()
    done = subprocess.run(
        [dot, "-Tsvg"], input=graphviz_text(diagram), capture_output=True, text=True, check=False
    )
    if done.returncode != 0:
        raise RuntimeError(f"dot failed: {done.stderr.strip()}")
    return done.stdout
