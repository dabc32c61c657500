"""The registry's paper quotes against the paper itself."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from precondrl.experiments.registry import get_domain

PAPER_TEX = Path(__file__).resolve().parents[3] / "shared" / "spec" / "paper.tex"

# (method, env steps, success %, +- %, Dijkstra match %, path ratio, SPL)
TABLE_3 = [
    ("sv", 1e6, 70.8, 2.2, 76.4, 1.03, 0.68),
    ("se", 1e6, 68.4, 4.4, 75.9, 1.04, 0.66),
    ("sl", 6e6, 64.0, 2.1, 40.6, 1.11, 0.58),
]


def test_the_taxi_quotes_are_the_papers_table_3():
    r"""The paper's Table 3 (``paper.tex``, "Results on unseen endpoints never used as training goals")::

        SV: GNN  & $1$M & $70.8 \pm 2.2$ & $76.4$ & $1.03$ & $0.68$ \\
        SE: GNN  & $1$M & $68.4 \pm 4.4$ & $75.9$ & $1.04$ & $0.66$ \\
        SL: GNN  & $6$M & $64.0 \pm 2.1$ & $40.6$ & $1.11$ & $0.58$ \\

    (SE's route metrics once repeated SV's, and SL had none.)
    """
    paper = get_domain("astoria-taxi").paper
    assert set(paper) == {"sv", "se", "sl"}
    for method, steps, succ, std, match, ratio, spl in TABLE_3:
        p = paper[method]
        assert p["env_steps"] == steps
        assert p["success_mean"] == pytest.approx(succ / 100) and p["success_std"] == pytest.approx(std / 100)
        assert p["dijkstra_match"] == pytest.approx(match / 100)
        assert p["path_ratio"] == pytest.approx(ratio) and p["spl"] == pytest.approx(spl)
        assert math.isnan(p["norm_return"])  # the taxi table has no normalised return


@pytest.mark.skipif(not PAPER_TEX.is_file(), reason="the paper's source is not beside this checkout")
def test_table_3_above_is_read_from_the_paper_source():
    text = PAPER_TEX.read_text()
    rows = re.findall(r"(SV|SE|SL): GNN\s*&\s*\$(\d+)\$M\s*&\s*\$([\d.]+) \\pm ([\d.]+)\$\s*&\s*\$([\d.]+)\$\s*&"
                      r"\s*\$([\d.]+)\$\s*&\s*\$([\d.]+)\$", text)
    got = [(m.lower(), float(s) * 1e6, *(float(x) for x in rest)) for m, s, *rest in rows]
    assert got == TABLE_3
