"""The swarm summary's tables, pinned to the exact text they had before tables.format_table."""

import numpy as np

from formflight.runtime.linkstats import Budget, LinkStats, format_budgets, format_links
from formflight.runtime.summary import lateness_table

NAN = float("nan")


def test_link_table_is_unchanged():
    rows = [
        LinkStats("leader->1", "leader", 7, 124, 501, 499, 1, 0, 0.412, 0.9, 2.25, 13.5, 2, 0),
        LinkStats("plant->12", "state", 6, 116, 501, 501, 0, 3, NAN, NAN, NAN, NAN, 0, 17),
    ]
    assert format_links(rows) == (
        "link             kind     nums bytes   sent   recv  lost  rej  p50 ms  p90 ms  p99 ms"
        "  max ms  miss  stale\n" + "-" * 106 + "\n"
        "leader->1        leader      7   124    501    499     1    0   0.412   0.900   2.250"
        "   13.50     2      0\n"
        "plant->12        state       6   116    501    501     0    3     nan     nan     nan"
        "     nan     0     17"
    )


def test_budget_table_is_unchanged():
    rows = [
        Budget(1, 2, 100.0, 7, 12400.0, 32, 32400.0),
        Budget(12, 0, 99.55, 7, 12344.2, 32, 32254.2),
    ]
    assert format_budgets(rows) == (
        "drone out  msgs/s numbers/msg   bytes/s full-info numbers/msg full-info bytes/s\n"
        + "-" * 79
        + "\n"
        "    1   2   100.0           7     12400                    32             32400\n"
        "   12   0    99.5           7     12344                    32             32254\n"
        "(bytes/s per published stream; each out-neighbour link carries it once. The "
        "full-information observer shares estimates of S0, W0 and the leader state.)"
    )


def test_lateness_table_is_unchanged():
    late = {
        "drone-2": np.array([0.001, 0.0002, 0.03]),
        "plant": np.array([0.0001, 0.0003]),
        "leader": np.array([0.0, 0.0004]),
        "drone-1": np.array([]),  # a drone that never ticked has no row
    }
    assert lateness_table(late, {"drone-2": 3}, 0.01) == (
        "node        ticks late p50 ms   p99 ms   max ms > 1 period skipped\n" + "-" * 66 + "\n"
        "leader          2       0.200    0.396     0.40          0       -\n"
        "plant           2       0.200    0.298     0.30          0       -\n"
        "drone-2         3       1.000   29.420    30.00          1       3"
    )


def test_missing_cells_show_a_dash():
    from formflight.tables import format_table

    text = format_table([("a", ">6.2f"), ("b", "<4")], [(1.0, "x"), (None, None)])
    assert text.splitlines()[-1] == "     - -   "
