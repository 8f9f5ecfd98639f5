"""The README's Table 2 is copied by hand from the committed figures; these tests catch a copy
that drifts from them (a cell, or one seed's score in the list after it)."""
import re
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).parents[2]
LAYOUTS = ["cramped_room", "asymmetric_advantages", "coordination_ring", "forced_coordination", "counter_circuit"]
METHODS = ["e3t", "sp", "mep"]  # the README's column order


def _readme_table(columns: int) -> dict[str, list[str]]:
    """layout (or "average") -> the cells after it, from the README's table rows of that many columns."""
    rows = {}
    for line in (ROOT / "README.md").read_text().splitlines():
        cells = [c.strip() for c in line.split("|")[1:-1]]
        if len(cells) == columns and cells[0] in LAYOUTS + ["average"]:
            rows[cells[0]] = cells[1:]
    return rows


def _readme_rows() -> dict[str, list[str]]:
    """layout (or "average") -> the README's E3T, self-play and MEP cells."""
    rows = _readme_table(4)
    assert set(rows) == set(LAYOUTS + ["average"]), f"README's Table 2 has rows {sorted(rows)}"
    return rows


def _figure_cells() -> dict[str, dict[str, str]]:
    """method -> column -> "mean ± sem" from docs/figures/table2.md's H_proxy table."""
    text = (ROOT / "docs" / "figures" / "table2.md").read_text()
    table = text.split("### with partner h_proxy")[1].split("\n## ")[0]
    lines = [line for line in table.splitlines() if line.startswith("| ")]
    header = [c.strip() for c in lines[0].split("|")[1:-1]]
    return {cells[0]: dict(zip(header, cells, strict=True)) for cells in
            ([c.strip() for c in line.split("|")[1:-1]] for line in lines[1:])}


def test_the_readme_cells_are_the_committed_table2() -> None:
    figures = _figure_cells()
    for layout, cells in _readme_rows().items():
        for method, cell in zip(METHODS, cells, strict=True):
            assert cell.startswith(figures[method][layout] + " "), (layout, method, cell, figures[method][layout])


def test_the_seed_scores_after_each_cell_are_the_committed_games() -> None:
    games = pd.read_csv(ROOT / "docs" / "figures" / "eval_cache" / "games.csv.gz")
    games = games[games.partner_method == "h_proxy"]
    per_agent = games.groupby(["agent_method", "layout", "agent"]).sparse_return.mean()
    for layout, cells in _readme_rows().items():
        if layout == "average":
            continue
        for method, cell in zip(METHODS, cells, strict=True):
            listed = re.search(r"\(([\d., ]+)\)", cell).group(1)
            want = ", ".join(f"{score:.1f}" for score in per_agent[method][layout].to_numpy())
            assert listed == want, (layout, method)


def test_the_fcp_and_pbt_table_in_the_readme_is_the_committed_table2() -> None:
    """FCP and PBT have seed 0 only, on the layouts they have finished, so the README gives them a small
    table of means beside the other methods' (mean only), one row per layout where either has a cell."""
    figures = _figure_cells()
    rows = _readme_table(6)  # layout, FCP, PBT, E3T, self-play, MEP
    finished = {layout for layout in LAYOUTS if (figures["fcp"][layout], figures["pbt"][layout]) != ("–", "–")}
    assert set(rows) == finished, f"README's FCP/PBT table has rows {sorted(rows)}, Table 2 {sorted(finished)}"
    for layout, cells in rows.items():
        for method, cell in zip(["fcp", "pbt", "e3t", "sp", "mep"], cells, strict=True):
            assert cell == figures[method][layout].split(" ± ")[0], (layout, method, cell, figures[method][layout])
