"""Scenarios: the paper's suite, the command-line parser, friction segments and validation."""

from __future__ import annotations

import argparse
import math
import warnings

import numpy as np
import pytest

from woi.eval.config import EvalConfig, EvalConfigError, EvalThresholds
from woi.eval.scenarios import (
    PAPER_SCENARIO_NAMES,
    Scenario,
    ScenarioError,
    ScenarioRangeWarning,
    paper_scenarios,
    parse_scenario,
    parse_scenarios,
)


def test_paper_suite_names_and_fields():
    assert PAPER_SCENARIO_NAMES == (
        "mu=0.1", "mu=0.2", "mu=0.3", "mu=0.5", "mu=0.8", "mu=1.0", "1.0->0.1", "1.0->0.3"
    )
    uniform = paper_scenarios("uniform")
    assert [s.mus for s in uniform] == [(0.1,), (0.2,), (0.3,), (0.5,), (0.8,), (1.0,)]
    assert all(s.friction_segments() == [(-math.inf, math.inf, s.mus[0])] for s in uniform)
    t01, t03 = paper_scenarios("transitions")
    assert t01.friction_segments() == [(-math.inf, 0.5, 1.0), (0.5, math.inf, 0.1)]
    assert t03.friction_segments() == [(-math.inf, 0.5, 1.0), (0.5, math.inf, 0.3)]


def test_transition_switches_mu_where_it_should():
    s = parse_scenario("1.0->0.1")
    x = np.array([-1.0, 0.0, 0.49, 0.4999, 0.5, 0.51, 5.0, 100.0])
    np.testing.assert_array_equal(s.mu_at(x), [1.0, 1.0, 1.0, 1.0, 0.1, 0.1, 0.1, 0.1])
    custom = parse_scenario("0.8->0.2@1.5")
    assert custom.name == "0.8->0.2@1.5"
    assert custom.friction_segments() == [(-math.inf, 1.5, 0.8), (1.5, math.inf, 0.2)]
    np.testing.assert_array_equal(custom.mu_at([1.49, 1.5]), [0.8, 0.2])
    # The segments and mu_at describe the same field.
    for x0, x1, mu in custom.friction_segments():
        probe = x0 + 0.01 if math.isfinite(x0) else x1 - 0.01
        assert custom.mu_at(probe) == mu


@pytest.mark.parametrize(
    "text, name, mus, boundaries",
    [
        ("mu=0.4", "mu=0.4", (0.4,), ()),
        (" mu = 1 ", "mu=1.0", (1.0,), ()),
        ("1.0->0.3", "1.0->0.3", (1.0, 0.3), (0.5,)),
        ("1->0.3@0.5", "1.0->0.3", (1.0, 0.3), (0.5,)),  # the paper's distance: canonical name
        ("0.8 -> 0.2 @ 1.5m", "0.8->0.2@1.5", (0.8, 0.2), (1.5,)),
        ("0.3->0.9@0", "0.3->0.9@0.0", (0.3, 0.9), (0.0,)),
    ],
)
def test_parser(text, name, mus, boundaries):
    s = parse_scenario(text)
    assert (s.name, s.mus, s.boundaries) == (name, mus, boundaries)
    assert parse_scenario(s.name) == s  # names round-trip


def test_groups_lists_and_duplicates():
    assert [s.name for s in parse_scenarios("paper")] == list(PAPER_SCENARIO_NAMES)
    got = parse_scenarios(["mu=0.3,1.0->0.1", "transitions", "mu=0.3"])
    assert [s.name for s in got] == ["mu=0.3", "1.0->0.1", "1.0->0.3"]


@pytest.mark.parametrize(
    "text, match",
    [
        ("ice", "unknown scenario 'ice'"),
        ("mu=", "unknown scenario"),
        ("mu=2.5", r"mu=2.5 .*outside the accepted range \[0.0, 2.0\]"),
        ("mu=-0.1", "outside the accepted range"),
        ("1.0->3.0", "mu=3.0"),
        ("1.0->0.1@-0.5", "negative"),
    ],
)
def test_bad_scenarios_raise_clear_errors(text, match):
    with pytest.raises(ScenarioError, match=match):
        parse_scenario(text)


def test_outside_training_range_warns_but_works():
    with pytest.warns(ScenarioRangeWarning, match=r"training range \[0.1, 1.0\]"):
        s = parse_scenario("mu=1.5")
    assert s.mus == (1.5,)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parse_scenarios("paper")  # the paper's own suite is inside the range: no warning


def test_scenario_invariants():
    with pytest.raises(ScenarioError, match="increase"):
        Scenario("x", mus=(1.0, 0.5, 0.2), boundaries=(2.0, 1.0))
    with pytest.raises(ScenarioError, match="boundaries"):
        Scenario("x", mus=(1.0, 0.5), boundaries=())
    three = Scenario("steps", mus=(1.0, 0.5, 0.2), boundaries=(1.0, 2.0))
    assert three.friction_segments()[1] == (1.0, 2.0, 0.5)


def test_eval_config_validates_before_anything_runs():
    cfg = EvalConfig()
    assert cfg.episodes == 1000 and cfg.command == (1.0, 0.0, 0.0)
    assert cfg.scenarios == PAPER_SCENARIO_NAMES
    assert EvalConfig(scenarios=("1->0.1", "mu=1")).scenarios == ("1.0->0.1", "mu=1.0")
    with pytest.raises(ScenarioError, match="unknown scenario 'snow'"):
        EvalConfig(scenarios=("snow",))
    with pytest.raises(EvalConfigError, match="episodes=0"):
        EvalConfig(episodes=0)
    with pytest.raises(EvalConfigError, match="slip_speed_mps=-1"):
        EvalThresholds(slip_speed_mps=-1)


def test_thresholds_describe_names_every_threshold():
    th = EvalThresholds()
    text = th.describe()
    assert th.dt == pytest.approx(0.02) and th.time_limit_s == pytest.approx(20.0)
    for needle in ("1000 steps at 50 Hz", "20 s", "5 m", "0.45 m", "70°", "5 N", "0.15 m/s"):
        assert needle in text, needle
    assert "never fell" in text
    assert "before any fall" in EvalThresholds(success_requires_survival=False).describe()
    assert EvalConfig(episodes=7).describe().startswith("Evaluation: 7 episodes")


def test_cli_arguments_round_trip():
    parser = argparse.ArgumentParser()
    EvalConfig.add_arguments(parser)
    args = parser.parse_args(
        ["--episodes", "20", "--scenarios", "mu=0.4", "0.8->0.2@1.5", "--v-slip", "0.2"]
    )
    cfg = EvalConfig.from_args(args)
    assert cfg.episodes == 20
    assert cfg.scenarios == ("mu=0.4", "0.8->0.2@1.5")
    assert cfg.thresholds.slip_speed_mps == 0.2
    assert EvalConfig.from_args(parser.parse_args([])) == EvalConfig()


def test_tile_mus_for_the_env_floor():
    """The env's floor: 0.5 m tiles from x = -4 m. A robot starting at x = 0 meets μ = 0.1 from the
    tile [0.5, 1.0) on; one starting at x = 1.0 from [1.5, 2.0) on."""
    edges = -4.0 + 0.5 * np.arange(65)
    s = parse_scenario("1.0->0.1")
    mus = s.tile_mus(edges, 0.0)
    assert mus.shape == (64,)
    first_ice = int(np.flatnonzero(mus == 0.1)[0])
    assert edges[first_ice] == 0.5 and (mus[:first_ice] == 1.0).all() and (mus[first_ice:] == 0.1).all()
    both = s.tile_mus(edges, np.array([0.0, 1.0]))
    assert both.shape == (2, 64)
    assert edges[np.flatnonzero(both[1] == 0.1)[0]] == 1.5
    np.testing.assert_allclose(s.boundary_offset(edges, np.array([0.0, 0.1, 0.25])), [0.0, 0.1, 0.25])
    assert parse_scenario("mu=0.3").boundary_offset(edges, 0.1) == 0.0
    with pytest.raises(ScenarioError, match="increasing"):
        s.tile_mus(edges[::-1])
