"""fit_lighting's option groups: each a frozen value checked when it is built, and the entry point
refusing a wrong type for a group by the argument's name; at most 12 keyword options.

No fit is solved here: every check runs before the data are looked at (tiny arrays suffice), so
the file takes well under a second.
"""

from __future__ import annotations

import dataclasses
import inspect
import math

import numpy as np
import pytest

from invlight.errors import InvlightError
from invlight.fit import (Albedo, Cauchy, FitThresholds, Huber, LeastSquares, NonNegative, Ridge, Selection, Solver,
                          fit_lighting, fit_stream, loss_named)
from invlight.lights import SH, Directional

IMAGE = np.ones((4, 4, 3), np.float32)
NORMALS = np.dstack([np.zeros((4, 4, 2)), np.ones((4, 4, 1))]).astype(np.float32)

# --- each group validates when built ------------------------------------------------------

BAD_VALUES = [
    ("Huber zero scale", lambda: Huber(0.0), r"Huber\(scale=\.\.\.\) must be a finite number > 0 or None; got 0\.0"),
    ("Huber negative scale", lambda: Huber(-0.1), r"Huber\(scale=\.\.\.\) .*got -0\.1"),
    ("Cauchy infinite scale", lambda: Cauchy(math.inf), r"Cauchy\(scale=\.\.\.\) must be a finite number .*got inf"),
    ("Cauchy NaN scale", lambda: Cauchy(math.nan), r"Cauchy\(scale=\.\.\.\) .*got nan"),
    ("Huber boolean scale", lambda: Huber(True), r"Huber\(scale=\.\.\.\) .*got True"),
    ("Huber text scale", lambda: Huber("0.1"), r"Huber\(scale=\.\.\.\) .*got '0\.1'"),
    ("Ridge negative", lambda: Ridge(-1.0), r"Ridge\(weight=\.\.\.\) must be a finite number >= 0; got -1\.0"),
    ("Ridge NaN", lambda: Ridge(math.nan), r"Ridge\(weight=\.\.\.\) .*got nan"),
    ("Ridge None", lambda: Ridge(None), r"Ridge\(weight\) takes a number >= 0; got None"),
    ("Albedo text", lambda: Albedo("estimate"), r"Albedo\(value\) is a number or an array; got 'estimate'"),
    ("Albedo known not a bool", lambda: Albedo(1.0, known="no"), r"Albedo\(known=\.\.\.\) is True or False; got 'no'"),
    ("Selection negative erode", lambda: Selection(erode=-1), r"Selection\(erode=\.\.\.\) is an integer .* >= 0; got -1"),
    ("Selection fractional erode", lambda: Selection(erode=1.5), r"Selection\(erode=\.\.\.\) .*got 1\.5"),
    ("Selection boolean erode", lambda: Selection(erode=True), r"Selection\(erode=\.\.\.\) .*got True"),
    ("Selection zero shadow ratio", lambda: Selection(shadow_ratio=0.0), r"Selection\(shadow_ratio=\.\.\.\) .*got 0\.0"),
    ("Selection negative clip", lambda: Selection(clip_level=-1.0), r"Selection\(clip_level=\.\.\.\) .*got -1\.0"),
    ("Solver unknown method", lambda: Solver(method="adam"),
     r"Solver\(method=\.\.\.\) must be one of auto, normal-equations, levenberg-marquardt; got 'adam'"),
    ("Solver zero steps", lambda: Solver(max_steps=0), r"Solver\(max_steps=\.\.\.\) must be an integer >= 1; got 0"),
    ("Solver fractional steps", lambda: Solver(max_steps=2.5), r"Solver\(max_steps=\.\.\.\) .*got 2\.5"),
    ("Solver zero starts", lambda: Solver(starts=0), r"Solver\(starts=\.\.\.\) must be an integer >= 1; got 0"),
    ("Solver negative rtol", lambda: Solver(rtol=-1e-6), r"Solver\(rtol=\.\.\.\) .*got -1e-06"),
    ("Solver NaN atol", lambda: Solver(atol=math.nan), r"Solver\(atol=\.\.\.\) .*got nan"),
    ("Solver throw not a bool", lambda: Solver(throw=1), r"Solver\(throw=\.\.\.\) is True or False; got 1"),
    ("Solver thresholds a dict", lambda: Solver(thresholds={"summed_pixels": 0}),
     r"Solver\(thresholds=\.\.\.\) must be a FitThresholds; got dict"),
    ("SH negative order", lambda: SH(-1), r"SH\(order\) takes an integer order >= 0; got -1"),
    ("SH fractional order", lambda: SH(2.5), r"SH\(order\) .*got 2\.5"),
    ("Directional no light", lambda: Directional(0), r"Directional\(count\) takes an integer count >= 1 of lights; got 0"),
    ("Directional unknown ambient", lambda: Directional(ambient="sky"),
     r"Directional\(ambient\) must be one of constant, linear, none; got 'sky'"),
    ("unknown loss name", lambda: loss_named("tukey"), r"unknown loss 'tukey'; expected one of none, huber, cauchy"),
    ("least squares with a scale", lambda: loss_named("none", 0.1), r"a residual scale applies to a robust loss"),
]


@pytest.mark.parametrize("case, build, message", BAD_VALUES, ids=[c[0] for c in BAD_VALUES])
def test_a_bad_value_raises_when_the_group_is_built(case, build, message):
    with pytest.raises(InvlightError, match=message):
        build()


def test_good_values_are_normalised_and_the_groups_are_frozen_values():
    assert Huber(1).scale == 1.0 and isinstance(Huber(1).scale, float) and Huber().scale is None
    assert Solver(max_steps=np.int64(8)).max_steps == 8 and type(Solver(max_steps=np.int64(8)).max_steps) is int
    assert Selection(erode=np.int32(2)).erode == 2 and type(Selection(erode=np.int32(2)).erode) is int
    assert Ridge(0).weight == 0.0 and Selection(clip_level=1).clip_level == 1.0
    assert SH(np.int64(3)).order == 3 and Directional(np.int64(2)).count == 2
    # Values, not identities: equal options compare (and hash) equal.
    assert Solver(rtol=1e-6) == Solver(rtol=1e-6) and hash(Huber(0.1)) == hash(Huber(0.1))
    assert Cauchy(0.1) != Huber(0.1)
    for group in (Huber(0.1), Ridge(1e-3), Albedo(0.5), Selection(erode=1), Solver(), SH(2), Directional(1)):
        field = dataclasses.fields(group)[0].name
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(group, field, getattr(group, field))
    assert loss_named("huber", 0.01) == Huber(0.01) and loss_named("none") == LeastSquares()


# --- fit_lighting refuses a wrong type for each group, naming the argument ------------------

WRONG_TYPES = [
    ("model", dict(model="directional"), r"fit_lighting\(model=\.\.\.\) takes LightModel .*got 'directional'"),
    ("loss", dict(loss="huber"), r"fit_lighting\(loss=\.\.\.\) takes LeastSquares or Huber or Cauchy .*got 'huber'"),
    ("loss as a prior", dict(loss=Ridge(1e-3)), r"fit_lighting\(loss=\.\.\.\) takes .*got Ridge"),
    ("priors as a number", dict(priors=1e-3), r"fit_lighting\(priors=\.\.\.\) takes Ridge or NonNegative .*got 0\.001"),
    ("priors holding a loss", dict(priors=(Ridge(1e-3), Huber())), r"fit_lighting\(priors=\.\.\.\) takes .*got Huber"),
    ("priors twice", dict(priors=(Ridge(1e-3), Ridge(1e-2))), r"fit_lighting\(priors=\.\.\.\) takes each prior at most once"),
    ("albedo as text", dict(albedo="estimate"), r"fit_lighting\(albedo=\.\.\.\) takes a number, an array or Albedo"),
    ("select as a dict", dict(select={"erode": 2}), r"fit_lighting\(select=\.\.\.\) takes Selection .*got \{'erode': 2\}"),
    ("solver as a dict", dict(solver={"max_steps": 8}), r"fit_lighting\(solver=\.\.\.\) takes Solver .*got \{'max_steps': 8\}"),
    ("solver as a method", dict(solver="levenberg-marquardt"), r"fit_lighting\(solver=\.\.\.\) takes Solver"),
]


@pytest.mark.parametrize("case, options, message", WRONG_TYPES, ids=[c[0] for c in WRONG_TYPES])
def test_fit_lighting_refuses_a_wrong_type_for_a_group_by_its_name(case, options, message):
    with pytest.raises(InvlightError, match=message):
        fit_lighting(IMAGE, NORMALS, **options)


def test_fit_stream_refuses_what_a_stream_cannot_do():
    chunks = [(IMAGE, NORMALS)]
    with pytest.raises(InvlightError, match=r"a streamed fit does not take NonNegative\(\)"):
        fit_stream(chunks, priors=NonNegative())
    with pytest.raises(InvlightError, match=r"\(priors=\.\.\.\) takes Ridge or NonNegative .*got 0\.001"):
        fit_stream(chunks, priors=1e-3)
    with pytest.raises(InvlightError, match=r"\(solver=\.\.\.\) takes Solver"):
        fit_stream(chunks, solver={"throw": True})
    with pytest.raises(InvlightError, match=r"fit_stream\(select=\.\.\.\) takes Selection"):
        fit_stream(chunks, select=1.0)


# --- at most 12 keyword options ---------------------------------------------------------------


def test_fit_lighting_takes_at_most_12_keyword_options_each_a_group_or_an_array():
    parameters = list(inspect.signature(fit_lighting).parameters.values())
    assert [p.name for p in parameters[:2]] == ["images", "normals"]
    options = parameters[2:]
    # No **kwargs (it would take any number) and no positional option: keyword-only, counted.
    assert all(p.kind is inspect.Parameter.KEYWORD_ONLY for p in options), [(p.name, p.kind) for p in options]
    assert len(options) <= 12, [p.name for p in options]
    # The groups' defaults are the groups' own defaults (the documented ones).
    defaults = {p.name: p.default for p in options}
    assert defaults["model"] == SH(2) and defaults["loss"] == LeastSquares()
    assert defaults["select"] == Selection() and defaults["solver"] == Solver()
    assert defaults["solver"].thresholds == FitThresholds() and defaults["priors"] == ()
