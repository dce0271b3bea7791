"""Tests for ddism_lab.dictionary: builders, values, shapes, validation, specs, composition."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest

from ddism_lab.dictionary import Dictionary, DictionaryError

BUILDERS = {
    "paper_extended": (Dictionary.paper_extended, 2, 9),
    "paper_true": (Dictionary.paper_true, 2, 6),
    "poly_2_2": (lambda: Dictionary.polynomial(2, 2), 2, 5),
    "poly_3_3": (lambda: Dictionary.polynomial(3, 3), 3, 3 + 6 + 10),
    "poly_3_3_pure": (lambda: Dictionary.polynomial(3, 3, include_interactions=False), 3, 3 + 6),
    "poly_4_1": (lambda: Dictionary.polynomial(4, 1), 4, 4),
    "custom": (lambda: Dictionary(3, ["x1*x3", "1", "exp(-x2**2)"]), 3, 6),
    "config_poly": (
        lambda: Dictionary.from_config({"kind": "polynomial", "n_states": 2, "degree": 3}),
        2,
        9,
    ),
    "config_paper_extra": (
        lambda: Dictionary.from_config({"kind": "paper_true", "extra_terms": ["tanh(x1)"]}),
        2,
        7,
    ),
}


@pytest.mark.parametrize("name", BUILDERS)
@pytest.mark.parametrize("batch", [(), (5,), (4, 3), (2, 3, 4)])
def test_shapes_for_every_builder(name, batch):
    build, n, z = BUILDERS[name]
    d = build()
    assert (d.n_states, d.n_features, d.n_nonlinear) == (n, z, z - n)
    assert len(d.feature_names) == z and len(d.nonlinear_terms) == z - n
    X = np.random.default_rng(1).normal(size=(*batch, n))
    Z = d.transform(X)
    assert Z.shape == (*batch, z) and Z.dtype == np.float64
    assert d.transform_nonlinear(X).shape == (*batch, z - n)
    np.testing.assert_array_equal(Z[..., :n], X)  # linear block first
    np.testing.assert_array_equal(Z[..., n:], d.transform_nonlinear(X))


def _paper_extended_by_hand(x1, x2):
    return np.stack(
        [
            x1,
            x2,
            x1**2,
            x1 * x2,
            x2**2,
            np.sin(x1 * x2),
            np.cos(x1 * x2),
            np.log(1 + x1**2),
            np.log(1 + x2**2),
        ],
        axis=-1,
    )


@pytest.mark.parametrize("point", [(0.0, 0.0), (1.0, -2.0), (0.3, 0.7), (-3.0, 5.0)])
def test_paper_dictionaries_values(point):
    x = np.array(point)
    ext = Dictionary.paper_extended().transform(x)
    np.testing.assert_allclose(ext, _paper_extended_by_hand(*point), rtol=1e-14)
    true = Dictionary.paper_true().transform(x)
    x1, x2 = point
    expected = [x1, x2, x1**2, x1 * x2, np.log(1 + x2**2), np.cos(x1 * x2)]
    np.testing.assert_allclose(true, expected, rtol=1e-14)


def test_origin_is_not_mapped_to_zero():
    assert Dictionary.paper_extended().transform(np.zeros(2))[6] == 1.0  # cos(0)
    assert Dictionary.paper_true().transform(np.zeros(2))[5] == 1.0
    np.testing.assert_array_equal(Dictionary(2, ["1"]).transform(np.zeros((3, 2)))[:, 2], 1.0)


def test_batched_n_t_n_input_matches_per_sample():
    d = Dictionary.paper_extended()
    X = np.random.default_rng(2).uniform(-2, 2, size=(6, 40, 2))
    Z = d.transform(X)
    assert Z.shape == (6, 40, 9)
    np.testing.assert_allclose(Z, _paper_extended_by_hand(X[..., 0], X[..., 1]), rtol=1e-14)
    np.testing.assert_allclose(Z[3, 17], d.transform(X[3, 17]))


def test_feature_names_and_index():
    d = Dictionary.paper_extended()
    assert d.feature_names == (
        "x1",
        "x2",
        "x1**2",
        "x1*x2",
        "x2**2",
        "sin(x1*x2)",
        "cos(x1*x2)",
        "log(1 + x1**2)",
        "log(1 + x2**2)",
    )
    true = Dictionary.paper_true()
    assert [d.index(f) for f in true.feature_names] == [0, 1, 2, 3, 8, 6]
    assert d.index(" x1 * x2 ") == 3
    with pytest.raises(DictionaryError, match="not in"):
        d.index("tanh(x1)")


def test_polynomial_ordering_and_strings():
    assert Dictionary.polynomial(2, 2).nonlinear_terms == ("x1**2", "x1*x2", "x2**2")
    assert Dictionary.polynomial(3, 2).nonlinear_terms == (
        "x1**2",
        "x1*x2",
        "x1*x3",
        "x2**2",
        "x2*x3",
        "x3**2",
    )
    assert Dictionary.polynomial(2, 1).n_nonlinear == 0
    X = np.array([2.0, 3.0])
    np.testing.assert_allclose(
        Dictionary.polynomial(2, 3).transform(X), [2, 3, 4, 6, 9, 8, 12, 18, 27]
    )


@pytest.mark.parametrize(
    ("call", "fragment"),
    [
        (lambda: Dictionary.polynomial(2, 0), "degree must be a positive integer, got 0"),
        (lambda: Dictionary.polynomial(2, -1), "degree must be a positive integer, got -1"),
        (lambda: Dictionary.polynomial(2, "a"), "degree must be a positive integer, got 'a'"),
        (lambda: Dictionary.polynomial(2, 2.0), "degree must be a positive integer"),
        (lambda: Dictionary.polynomial(2, True), "degree must be a positive integer"),
        (lambda: Dictionary.polynomial(0, 2), "n_states must be a positive integer, got 0"),
        (lambda: Dictionary.polynomial(2, 2, include_interactions="no"), "true or false"),
        (lambda: Dictionary(0, []), "n_states must be a positive integer, got 0"),
        (lambda: Dictionary(-2, ["x1**2"]), "n_states must be a positive integer"),
        (lambda: Dictionary(2, ["x1**2", "x1*x2", "x1**2"]), "[2]: 'x1**2' duplicates"),
        (lambda: Dictionary(2, ["x1*x2", "x1 * x2"]), "duplicates dictionary.terms[0]"),
        (lambda: Dictionary(2, ["x1"]), "dictionary.terms[0]: 'x1' is affine"),
        (lambda: Dictionary(2, ["x1**2", "2*x1"]), "dictionary.terms[1]: '2*x1' is affine"),
        (lambda: Dictionary(2, ["x1 - 3*x2 + 1"]), "linear block x1..x2 is always included"),
        (lambda: Dictionary(2, ["x3**2"]), "dictionary.terms[0]: 'x3**2' is not allowed"),
        (lambda: Dictionary(2, ["sin(t)"]), "unknown variable 't'"),
        (lambda: Dictionary(2, "x1**2"), "must be a list of expression strings"),
        (lambda: Dictionary(2, [3]), "expected an expression string"),
        (lambda: Dictionary(2, ["x1**2"], names=["a", "b"]), "names must be 1 strings"),
        (lambda: Dictionary(2, ["x1**2"], key="net.dict.terms"), None),
    ],
)
def test_bad_parameters_give_clear_errors(call, fragment):
    if fragment is None:
        call()
        return
    with pytest.raises(DictionaryError) as info:
        call()
    assert fragment in str(info.value)


def test_wrong_x_shape_names_both_shapes():
    d = Dictionary.paper_extended()
    for bad in (np.zeros((4, 3)), np.zeros(()), np.zeros((2, 5, 1))):
        with pytest.raises(DictionaryError) as info:
            d.transform(bad)
        assert str(bad.shape) in str(info.value) and "(..., 2)" in str(info.value)
    with pytest.raises(DictionaryError, match="real"):
        d.transform(np.zeros(2, dtype=complex))
    assert isinstance(DictionaryError("x"), ValueError)


@pytest.mark.parametrize("name", BUILDERS)
def test_spec_round_trip(name):
    d = BUILDERS[name][0]()
    spec = d.to_spec()
    assert json.loads(json.dumps(spec)) == spec  # plain JSON data
    again = Dictionary.from_spec(spec)
    assert again == d and hash(again) == hash(d)
    assert pickle.loads(pickle.dumps(d)) == d
    assert eval(repr(d), {"Dictionary": Dictionary}) == d  # noqa: S307 - repr round trip


def test_names_are_labels_only():
    d = Dictionary(2, ["x1**2", "cos(x1*x2)"], names=["x1^2", "c12"])
    assert d.feature_names == ("x1", "x2", "x1^2", "c12")
    assert d.to_spec()["names"] == ["x1^2", "c12"]
    assert Dictionary.from_spec(d.to_spec()) == d
    assert d != Dictionary(2, ["x1**2", "cos(x1*x2)"])


def test_from_spec_errors():
    with pytest.raises(DictionaryError, match=r"unknown keys \['kind'\]"):
        Dictionary.from_spec({"n_states": 2, "terms": [], "kind": "custom"})
    with pytest.raises(DictionaryError, match=r"dictionary\.terms is required"):
        Dictionary.from_spec({"n_states": 2})


def test_add_concatenates_and_deduplicates():
    a = Dictionary(2, ["x1**2", "x1*x2"])
    b = Dictionary(2, ["x1 * x2", "sin(x1)", "x1**2", "1"])
    c = a + b
    assert c.nonlinear_terms == ("x1**2", "x1*x2", "sin(x1)", "1")
    assert c.n_features == 6
    assert Dictionary.paper_true() + Dictionary.paper_extended() == Dictionary(
        2, list(Dictionary.paper_true().nonlinear_terms) + ["x2**2", "sin(x1*x2)", "log(1 + x1**2)"]
    )
    assert a + Dictionary.polynomial(2, 1) == a
    with pytest.raises(DictionaryError, match="n_states 2 and 3"):
        a + Dictionary.polynomial(3, 2)
    with pytest.raises(TypeError):
        a + ["x2**2"]
    named = Dictionary(2, ["x1**2"], names=["sq"]) + Dictionary(2, ["x2**2"])
    assert named.feature_names == ("x1", "x2", "sq", "x2**2")


def test_from_config_kinds():
    assert Dictionary.from_config({"kind": "paper_extended"}) == Dictionary.paper_extended()
    assert Dictionary.from_config({"kind": "paper_true", "n_states": 2}) == Dictionary.paper_true()
    poly = Dictionary.from_config(
        {"kind": "polynomial", "n_states": 3, "degree": 2, "include_interactions": False}
    )
    assert poly == Dictionary.polynomial(3, 2, include_interactions=False)
    custom = Dictionary.from_config(
        {"kind": "custom", "n_states": 2, "terms": ["x1**3"], "extra_terms": ["x1**3", "x2**3"]}
    )
    assert custom.nonlinear_terms == ("x1**3", "x2**3")
    # keys set to None (e.g. inherited Hydra defaults) count as absent
    assert (
        Dictionary.from_config(
            {"kind": "paper_true", "degree": None, "terms": None, "extra_terms": None}
        )
        == Dictionary.paper_true()
    )


@pytest.mark.parametrize(
    ("cfg", "fragment"),
    [
        ({}, "dictionary.kind: is required"),
        ({"kind": "poly"}, "dictionary.kind: unknown kind 'poly'; choose one of paper_extended"),
        ({"kind": "polynomial", "n_states": 2}, "dictionary.degree is required"),
        ({"kind": "polynomial", "degree": 2}, "dictionary.n_states is required"),
        ({"kind": "polynomial", "n_states": 2, "degree": 0}, "dictionary.degree must be"),
        ({"kind": "custom", "n_states": 2}, "dictionary.terms is required"),
        ({"kind": "custom", "n_states": 2, "terms": ["x1.real"]}, "dictionary.terms[0]: 'x1.real"),
        ({"kind": "paper_true", "n_states": 3}, "dictionary.n_states: the paper dictionaries"),
        ({"kind": "paper_true", "degree": 3}, "dictionary.degree: not a valid key for kind"),
        ({"kind": "custom", "n_states": 2, "terms": [], "degre": 2}, "dictionary.degre: not a"),
        (
            {"kind": "paper_true", "extra_terms": ["x2"]},
            "dictionary.extra_terms[0]: 'x2' is affine",
        ),
        ({"kind": "paper_true", "extra_terms": "x1**3"}, "dictionary.extra_terms must be a list"),
        ("paper_true", "dictionary: expected a mapping"),
    ],
)
def test_from_config_errors(cfg, fragment):
    with pytest.raises(DictionaryError) as info:
        Dictionary.from_config(cfg)
    assert fragment in str(info.value)


def test_from_config_accepts_omegaconf():
    omegaconf = pytest.importorskip("omegaconf")
    cfg = omegaconf.OmegaConf.create(
        {"dictionary": {"kind": "custom", "n_states": 2, "terms": ["x1**2", "cos(x1*x2)"]}}
    )
    d = Dictionary.from_config(cfg.dictionary)
    assert d.nonlinear_terms == ("x1**2", "cos(x1*x2)")
    assert Dictionary.from_spec(omegaconf.OmegaConf.create(d.to_spec())) == d


def test_transform_is_vectorised_over_samples():
    d = Dictionary.paper_extended()
    X = np.random.default_rng(3).normal(size=(200_000, 2))
    Z = d.transform(X)  # one call per term, not per sample: fast
    assert Z.shape == (200_000, 9)
