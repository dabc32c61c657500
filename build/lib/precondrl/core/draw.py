"""Draw a precondition BN in the style of the paper's Figure 1.

Four rows, top to bottom: states (blue), predicates (light blue), subgoals (accent, white bold
text) and structural actions (amber). Uses the ``dot`` binary through the ``graphviz`` package
when both are installed, otherwise matplotlib with the same layered layout.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from precondrl.core.bn import PreconditionBN

__all__ = ["render", "to_dot"]

# colours of the paper's tikz styles (cAgent, cAccent, cAmber)
_STYLE = {
    "state": ("#2b6cb0", "#c3d7ee", "#1a202c", ""),
    "predicate": ("#5b8fc9", "#e9f0f8", "#1a202c", ""),
    "subgoal": ("#c05621", "#d9895a", "#ffffff", "bold"),
    "action": ("#b7791f", "#f6e0b5", "#1a202c", "bold"),
}


def _layers(bn: PreconditionBN) -> list[tuple[str, list[str]]]:
    return [
        ("state", list(bn.state_names)),
        ("predicate", list(bn.predicate_names)),
        ("subgoal", list(bn.subgoal_names)),
        ("action", [sa.name for sa in bn.structural]),
    ]


def _all_edges(bn: PreconditionBN) -> list[tuple[str, str, bool]]:
    """(parent, child, is_effect) - effect edges go from an action to the subgoal it serves."""
    edges = [(a, b, False) for a, b in bn.edges()]
    edges += [(sa.name, sa.serves, True) for sa in bn.structural if sa.serves is not None]
    return edges


def to_dot(bn: PreconditionBN) -> str:
    """DOT source: one rank per node type, rule parents -> action, dashed action -> served subgoal."""
    lines = [f'digraph "{bn.name}" {{', "  rankdir=TB; nodesep=0.25; ranksep=0.55;",
             '  node [shape=ellipse, style=filled, fontname="Helvetica", fontsize=10, penwidth=0.6];',
             '  edge [color="#666666", arrowsize=0.5, penwidth=0.6];']
    for kind, names in _layers(bn):
        line, fill, font, weight = _STYLE[kind]
        attrs = f'color="{line}", fillcolor="{fill}", fontcolor="{font}"'
        if weight:
            attrs += ', fontname="Helvetica-Bold"'
        lines.append("  { rank=same; " + " ".join(f'"{n}" [{attrs}];' for n in names) + " }")
    for a, b, effect in _all_edges(bn):
        lines.append(f'  "{a}" -> "{b}"' + (' [style=dashed, constraint=false];' if effect else ";"))
    lines.append("}")
    return "\n".join(lines)


def render(bn: PreconditionBN, path: str | Path) -> str:
    """Write a PNG or SVG of the BN; returns the path written."""
    path = Path(path)
    fmt = path.suffix.lstrip(".").lower() or "png"
    if fmt not in ("png", "svg", "pdf"):
        raise ValueError(f"cannot draw to {str(path)!r}: use a .png, .svg or .pdf file name")
    path.parent.mkdir(parents=True, exist_ok=True)
    if shutil.which("dot") is not None:
        try:
            import graphviz

            src = graphviz.Source(to_dot(bn))
            out = src.render(outfile=str(path), format=fmt, cleanup=True)
            return str(out)
        except ImportError:
            pass
    return _render_matplotlib(bn, path, fmt)


def _render_matplotlib(bn: PreconditionBN, path: Path, fmt: str) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Ellipse

    layers = _layers(bn)
    width = max(len(n) for _, n in layers)
    fig, ax = plt.subplots(figsize=(max(8.0, 1.9 * width), 5.2))
    pos: dict[str, tuple[float, float]] = {}
    for row, (_, names) in enumerate(layers):
        for i, n in enumerate(names):
            pos[n] = ((i + 0.5) * width / len(names), 3.0 - row)
    for a, b, effect in _all_edges(bn):
        (x0, y0), (x1, y1) = pos[a], pos[b]
        ax.annotate("", xy=(x1, y1 + (0.17 if y1 < y0 else -0.17)), xytext=(x0, y0 - (0.17 if y1 < y0 else -0.17)),
                    arrowprops=dict(arrowstyle="-|>", lw=0.5, color="#666666", ls="--" if effect else "-",
                                    connectionstyle="arc3,rad=0.25" if effect else "arc3"))
    for kind, names in layers:
        line, fill, font, weight = _STYLE[kind]
        w = min(1.75, 0.94 * width / len(names))
        for n in names:
            x, y = pos[n]
            ax.add_patch(Ellipse((x, y), w, 0.34, facecolor=fill, edgecolor=line, lw=0.7, zorder=3))
            ax.text(x, y, n.replace("_", " "), ha="center", va="center", fontsize=min(7.5, 5.2 * w), color=font,
                    fontweight=weight or "normal", zorder=4)
    for row, (kind, _) in enumerate(layers):
        ax.text(-0.6, 3.0 - row, kind + "s", ha="right", va="center", fontsize=8, style="italic", color="#444444")
    ax.set_xlim(-1.8, width + 0.2)
    ax.set_ylim(-0.5, 3.5)
    ax.axis("off")
    ax.set_title(f"precondition BN: {bn.name}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, format=fmt, dpi=150)
    plt.close(fig)
    return str(path)
