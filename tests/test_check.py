"""``formflight check`` as data: every condition of the paper, its numbers and its grade."""

import copy
import json
import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from formflight.core.controller import closed_loop_matrix
from formflight.gains import solver_for
from formflight.scenario import load_spec, parse_document
from formflight.scenario.checks import MARGIN_CAP, check, robustness_margin
from formflight.scenario.report import format_report

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
PAPER = tomllib.loads((EXAMPLES / "paper.toml").read_text())


def _doc(**changes: Any) -> dict[str, Any]:
    doc = copy.deepcopy(PAPER)
    for dotted, value in changes.items():
        node = doc
        keys = dotted.split("__")
        for k in keys[:-1]:
            node = node[k]
        node[keys[-1]] = value
    return doc


def _cond(report, words):
    (c,) = [c for c in report.conditions if words in c.name]
    return c


def test_paper_holds_everything_with_the_numbers():
    r = check(load_spec(EXAMPLES / "paper.toml"))
    assert r.status == 0
    assert all(c.ok for c in r.conditions)
    assert r.min_re_eig_H == pytest.approx(1.0)
    assert r.phi == 4 and r.q == 4
    np.testing.assert_allclose(r.alpha0, [0.0, 0.09, 0.0, 0.0], atol=1e-15)
    assert r.numbers_per_message == 7 and r.full_information_numbers == 16 + 12 + 4
    assert "s^4 + 0.09 s^2" in _cond(r, "minimal polynomial").detail
    assert "0 / 1 = 0" in _cond(r, "mu_alpha").detail
    assert "1 / 1 = 1" in _cond(r, "mu_zeta").detail
    for row in r.drones:
        assert row.rank_gamma == 3
        assert row.max_re_true is not None and row.max_re_true < 0
        assert row.margin is not None and row.margin > 1
    text = format_report(r)
    assert "Result: all conditions hold (exit 0)" in text
    assert "phi + 3 = 7" in text and "q^2 + 3q + q = 32" in text


def test_lemma1_gain_bounds():
    r = check(parse_document(_doc(gains__mu_zeta=0.5)))
    assert r.status == 1
    c = _cond(r, "mu_zeta")
    assert c.ok is False and c.drones == [1, 2, 3, 4, 5]
    assert "0.5 vs 1 / 1 = 1" in c.detail
    # a growing leader mode makes the mu_alpha bound bite
    leader = {"S0": [[0.1]], "W0": [[1.0], [0.0], [0.0]], "r0": [1.0]}
    r = check(parse_document(_doc(leader=leader, gains__mu_alpha=0.05)))
    c = _cond(r, "mu_alpha")
    assert c.ok is False and "0.1 / 1 = 0.1" in c.detail
    assert r.status == 1
    ok = check(parse_document(_doc(leader=leader, gains__mu_alpha=0.2)))
    assert _cond(ok, "mu_alpha").ok


def test_fragile_example_fails_the_true_closed_loop_for_drone_4():
    spec = load_spec(EXAMPLES / "fragile.toml")
    r = check(spec)
    assert r.status == 1
    c = _cond(r, "Hurwitz with the true")
    assert c.ok is False and c.drones == [4]
    row = r.drones[3]
    assert row.max_re_true is not None and row.max_re_true > 0
    assert row.margin is not None and 0 < row.margin < 1
    # the margin is where the loop stops being Hurwitz (Gamma_4 = 1 - 0.3 s)
    alpha0 = np.asarray(r.alpha0)
    _, K = solver_for(spec.E_nom[3], spec.Gamma_nom[3], spec.kappa[3])(alpha0)
    for s, hurwitz in ((0.99 * row.margin, True), (1.01 * row.margin, False)):
        M = closed_loop_matrix(
            K, alpha0, spec.E_nom[3] + s * spec.dE[3], spec.Gamma_nom[3] + s * spec.dGamma[3]
        )
        assert (np.linalg.eigvals(M).real.max() < 0) == hurwitz
    assert math.isinf(r.drones[0].margin)  # no uncertainty on drone 1
    assert "valid, but a sufficient condition fails (exit 1)" in format_report(r)


def test_standing_assumptions_give_status_2_and_the_rest_is_still_reported():
    r = check(parse_document(_doc(graph__edges=PAPER["graph"]["edges"][:4])))
    assert r.status == 2
    c = _cond(r, "Assumption 1")
    assert c.ok is False and c.drones == [4, 5]
    assert "drones 4, 5" in c.detail
    assert _cond(r, "mu_zeta").ok is None  # min Re eig(H) = 0: the bound is not defined

    r = check(parse_document(_doc(drones__Gamma_nom=[1.0, 0.0, 1.0, 1.0, 1.0])))
    assert r.status == 2
    assert _cond(r, "rank").drones == [2]
    assert r.drones[1].rank_gamma == 0 and r.drones[1].max_re_true is None
    assert r.drones[0].max_re_true is not None  # the other drones are still checked

    leader = {
        "S0": [[-0.2, 0.0], [0.0, 0.0]],
        "W0": [[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]],
        "r0": [1.0, 1.0],
    }
    r = check(parse_document(_doc(leader=leader)))
    assert r.status == 2
    assert "-0.2" in _cond(r, "leader modes").detail
    assert "INVALID" in format_report(r)


def test_non_minimal_explicit_leader_is_noted():
    # a chain of three integrators of which r0 excites only two: x(t) = t needs degree 2
    leader = {
        "S0": [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]],
        "W0": [[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]],
        "r0": [0.0, 1.0, 0.0],
    }
    r = check(parse_document(_doc(leader=leader)), margins=False)
    assert r.phi == 3 and r.status == 0
    assert "needs only degree 2" in _cond(r, "minimal polynomial").detail


def test_robustness_margin_edge_cases():
    alpha0 = np.array([0.0, 0.09, 0.0, 0.0])
    E, G = -2.0 * np.eye(3), np.eye(3)
    _, K = solver_for(E, G, np.array(0.5))(alpha0)
    assert math.isinf(robustness_margin(K, alpha0, E, G, 0 * E, 0 * G))
    assert robustness_margin(K, alpha0, E, G, 0 * E, G) == MARGIN_CAP  # more gain: never fails
    m = robustness_margin(K, alpha0, E, G, 0 * E, -G)  # less gain
    assert 0 < m < 0.2
    _, K_bad = solver_for(E, G, np.array(0.01))(alpha0)
    if np.linalg.eigvals(closed_loop_matrix(K_bad, alpha0, E, G)).real.max() >= 0:
        assert robustness_margin(K_bad, alpha0, E, G, 0 * E, G) == 0.0


@pytest.mark.parametrize(
    ("name", "status"),
    [
        ("paper.toml", 0),
        ("helix-ring.toml", 0),
        ("grid-50.toml", 0),
        ("multitone-star-chain.yaml", 0),
        ("random-uncertainty.toml", 0),
        ("fragile.toml", 1),
    ],
)
def test_examples_status(name, status):
    r = check(load_spec(EXAMPLES / name), margins=name != "grid-50.toml")
    assert r.status == status, format_report(r)


def test_random_uncertainty_margins_are_finite_and_above_one():
    r = check(load_spec(EXAMPLES / "random-uncertainty.toml"))
    margins = [row.margin for row in r.drones]
    assert all(m is not None and m > 1 for m in margins)
    assert any(m is not None and m < MARGIN_CAP for m in margins)


def test_report_as_json():
    d = json.loads(check(load_spec(EXAMPLES / "fragile.toml")).to_json())
    assert d["status"] == 1
    assert d["drones"][0]["margin"] == "inf"
    assert {c["grade"] for c in d["conditions"]} == {"standing", "sufficient", "info"}
