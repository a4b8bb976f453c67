"""ImpulseResponseModel: validation, simulate, compatibility checks and the .npz file format."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mvmpc.identification import ImpulseResponseModel, ModelCompatibilityError, ModelFileError


def make_model(m: int = 6, ny: int = 3, nu: int = 2, nd: int = 4, seed: int = 0, **kw):
    rng = np.random.default_rng(seed)
    args = dict(
        g=rng.normal(size=(m, ny, nu)),
        gamma=rng.normal(size=(m, ny, nd)),
        sampling_time_s=2.0,
        output_names=[f"N{i:02d}" for i in range(ny)],
        input_names=[f"pf_ref:DG{4 + j}" for j in range(nu)],
        disturbance_names=[f"{('p_mw', 'q_mvar')[j % 2]}:DG{1 + j // 2}" for j in range(nd)],
        operating_point="7am",
        network="benchmark:abc123",
        method="step",
        plant_version="plant-0.1",
        info={"nrmse": [0.9, 0.95], "note": "test", "nested": {"a": 1}},
    )
    args.update(kw)
    return ImpulseResponseModel(**args)


# ----------------------------------------------------------------- validation
def test_valid_model_properties() -> None:
    mdl = make_model()
    assert (mdl.M, mdl.ny, mdl.nu, mdl.nd) == (6, 3, 2, 4)
    assert isinstance(mdl.output_names, tuple)
    assert not mdl.g.flags.writeable
    with pytest.raises(AttributeError):
        mdl.M = 3  # type: ignore[misc]


def test_arrays_are_copied() -> None:
    g = np.ones((2, 1, 1))
    mdl = ImpulseResponseModel(g=g, gamma=np.zeros((2, 1, 0)), sampling_time_s=1.0,
                               output_names=["N1"], input_names=["pf_ref:DG4"])
    g[0] = 5.0
    assert mdl.g[0, 0, 0] == 1.0
    assert mdl.nd == 0


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"g": np.zeros((6, 3))}, "g must be 3-D"),
        ({"gamma": np.zeros((5, 3, 4))}, "gamma must have shape"),
        ({"gamma": np.zeros((6, 2, 4))}, "gamma must have shape"),
        ({"output_names": ["a", "b"]}, "output_names"),
        ({"input_names": ["pf_ref:DG4"]}, "input_names"),
        ({"disturbance_names": ["p_mw:DG1"]}, "disturbance_names"),
        ({"output_names": ["a", "a", "b"]}, "unique"),
        ({"output_names": "abc"}, "single string"),
        ({"sampling_time_s": 0.0}, "sampling_time_s"),
        ({"sampling_time_s": -2.0}, "sampling_time_s"),
        ({"sampling_time_s": float("nan")}, "sampling_time_s"),
        ({"g": np.full((6, 3, 2), np.nan)}, "finite"),
        ({"gamma": np.full((6, 3, 4), np.inf)}, "finite"),
        ({"method": "magic"}, "method"),
        ({"info": {"x": np.zeros(2)}}, "JSON"),
        ({"network": 3}, "network must be a string"),
        ({"g": np.zeros((0, 3, 2)), "gamma": np.zeros((0, 3, 4))}, "M >= 1"),
    ],
)
def test_invalid_models_raise(changes: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        make_model(**changes)


def test_equals() -> None:
    a, b = make_model(created="x"), make_model(created="x")
    assert a.equals(b) and a is not b
    assert not a.equals(make_model(created="x", seed=1))
    assert not a.equals(make_model(created="x", network="other"))


# -------------------------------------------------------------------- simulate
def direct_convolution(g, gamma, u, d, offset):
    """y[k] = offset + sum_{i=1..M, i<=k} g[i-1] u[k-i] + gamma[i-1] d[k-i], element by element."""
    m, ny, nu = g.shape
    nd = gamma.shape[2]
    n = u.shape[0]
    y = np.zeros((n, ny))
    for k in range(n):
        for o in range(ny):
            acc = 0.0
            for i in range(1, m + 1):
                if k - i < 0:
                    break
                for j in range(nu):
                    acc += g[i - 1, o, j] * u[k - i, j]
                for j in range(nd):
                    acc += gamma[i - 1, o, j] * d[k - i, j]
            y[k, o] = acc + (offset[o] if np.ndim(offset) else offset)
    return y


@pytest.mark.parametrize("n", [1, 4, 6, 7, 20])
def test_simulate_equals_direct_convolution(n: int) -> None:
    mdl = make_model(m=6)
    rng = np.random.default_rng(3)
    u = rng.normal(size=(n, mdl.nu))
    d = rng.normal(size=(n, mdl.nd))
    off = np.array([0.1, -0.2, 0.3])
    np.testing.assert_allclose(
        mdl.simulate(u, d, off), direct_convolution(mdl.g, mdl.gamma, u, d, off), rtol=1e-12,
        atol=1e-12,
    )
    np.testing.assert_allclose(
        mdl.simulate(u, d), direct_convolution(mdl.g, mdl.gamma, u, d, 0.0), rtol=1e-12, atol=1e-12
    )


def test_simulate_impulse_gives_coefficients() -> None:
    mdl = make_model(m=5, nd=0, disturbance_names=[], gamma=np.zeros((5, 3, 0)))
    u = np.zeros((8, 2))
    u[0, 1] = 1.0
    y = mdl.simulate(u)
    assert np.all(y[0] == 0.0)  # strictly proper
    np.testing.assert_array_equal(y[1:6], mdl.g[:, :, 1])
    assert np.all(y[6:] == 0.0)  # truncated after M
    s_u, s_d = mdl.step_response()
    np.testing.assert_allclose(s_u[-1], mdl.g.sum(axis=0))
    assert s_d.shape == (5, 3, 0)


def test_simulate_bad_shapes() -> None:
    mdl = make_model()
    with pytest.raises(ValueError, match="u must have shape"):
        mdl.simulate(np.zeros((5, 3)), np.zeros((5, 4)))
    with pytest.raises(ValueError, match="d must have shape"):
        mdl.simulate(np.zeros((5, 2)), np.zeros((4, 4)))
    with pytest.raises(ValueError, match="disturbances"):
        mdl.simulate(np.zeros((5, 2)))
    with pytest.raises(ValueError, match="y0_offset"):
        mdl.simulate(np.zeros((5, 2)), np.zeros((5, 4)), y0_offset=np.zeros(2))


# -------------------------------------------------------------- compatibility
def test_check_compatible_accepts_matching() -> None:
    mdl = make_model()
    mdl.check_compatible(
        output_names=mdl.output_names, input_names=list(mdl.input_names),
        disturbance_names=mdl.disturbance_names, sampling_time_s=2.0, network="benchmark:abc123",
    )
    mdl.check_compatible()  # nothing to check


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"sampling_time_s": 1.0}, "sampling time"),
        ({"network": "benchmark:other"}, "network"),
        ({"output_names": ["N00", "N01"]}, "output_names"),
        ({"output_names": ["N01", "N00", "N02"]}, "different order"),
        ({"input_names": ["pf_ref:DG4", "pf_ref:DG9"]}, "input_names"),
        ({"disturbance_names": []}, "disturbance_names"),
    ],
)
def test_check_compatible_rejects(kwargs: dict, match: str) -> None:
    with pytest.raises(ModelCompatibilityError, match=match):
        make_model().check_compatible(**kwargs)


def test_check_compatible_lists_all_problems() -> None:
    with pytest.raises(ModelCompatibilityError) as exc:
        make_model().check_compatible(sampling_time_s=4.0, network="x")
    assert "sampling time" in str(exc.value) and "network" in str(exc.value)
    assert isinstance(exc.value, ValueError)


# ----------------------------------------------------------------- save / load
def test_save_load_round_trip(tmp_path: Path) -> None:
    mdl = make_model(info={"fit": [0.91, 1.0 / 3.0], "tuple": (1, 2), "s": "é"})
    path = mdl.save(tmp_path / "model.npz")
    assert path == tmp_path / "model.npz" and path.is_file()
    back = ImpulseResponseModel.load(path)
    assert back.equals(mdl)
    assert np.array_equal(back.g, mdl.g) and back.g.dtype == np.float64
    assert np.array_equal(back.gamma, mdl.gamma)
    for name in ("sampling_time_s", "output_names", "input_names", "disturbance_names",
                 "operating_point", "network", "method", "plant_version", "mvmpc_version",
                 "created"):
        assert getattr(back, name) == getattr(mdl, name), name
    assert dict(back.info) == dict(mdl.info) == {"fit": [0.91, 1.0 / 3.0], "tuple": [1, 2],
                                                   "s": "é"}


def test_save_is_pickle_free(tmp_path: Path) -> None:
    path = make_model().save(tmp_path / "m.npz")
    with np.load(path, allow_pickle=False) as npz:
        assert set(npz.files) == {"g", "gamma", "metadata"}
        meta = json.loads(str(npz["metadata"]))
    assert meta["format"] == "mvmpc.ImpulseResponseModel"


@settings(max_examples=25, deadline=None)
@given(
    m=st.integers(1, 5), ny=st.integers(1, 3), nu=st.integers(1, 3), nd=st.integers(0, 3),
    t=st.floats(1e-3, 1e3), seed=st.integers(0, 10_000),
)
def test_round_trip_property(tmp_path_factory, m, ny, nu, nd, t, seed) -> None:
    mdl = make_model(m=m, ny=ny, nu=nu, nd=nd, seed=seed, sampling_time_s=t,
                     disturbance_names=[f"d{i}" for i in range(nd)], method="fir-ls")
    path = mdl.save(tmp_path_factory.mktemp("rt") / "m.npz")
    assert ImpulseResponseModel.load(path).equals(mdl)


def test_load_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "nope.npz"
    with pytest.raises(ModelFileError, match=r"nope\.npz"):
        ImpulseResponseModel.load(path)


def test_load_garbage_and_truncated(tmp_path: Path) -> None:
    bad = tmp_path / "garbage.npz"
    bad.write_bytes(b"this is not a zip file at all")
    with pytest.raises(ModelFileError, match=r"garbage\.npz"):
        ImpulseResponseModel.load(bad)
    good = make_model().save(tmp_path / "good.npz")
    cut = tmp_path / "cut.npz"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(ModelFileError, match=r"cut\.npz"):
        ImpulseResponseModel.load(cut)


def _write_npz(path: Path, **arrays) -> Path:
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)
    return path


def _meta(mdl: ImpulseResponseModel) -> dict:
    return mdl._metadata()


def test_load_missing_array(tmp_path: Path) -> None:
    mdl = make_model()
    path = _write_npz(tmp_path / "noarr.npz", g=mdl.g, metadata=np.array(json.dumps(_meta(mdl))))
    with pytest.raises(ModelFileError, match=r"noarr\.npz.*gamma"):
        ImpulseResponseModel.load(path)


@pytest.mark.parametrize("field", ["sampling_time_s", "output_names", "network", "info"])
def test_load_missing_metadata_field(tmp_path: Path, field: str) -> None:
    mdl = make_model()
    meta = _meta(mdl)
    del meta[field]
    path = _write_npz(tmp_path / "nofield.npz", g=mdl.g, gamma=mdl.gamma,
                      metadata=np.array(json.dumps(meta)))
    with pytest.raises(ModelFileError, match=rf"nofield\.npz.*{field}"):
        ImpulseResponseModel.load(path)


@pytest.mark.parametrize(
    ("metadata", "match"),
    [
        (np.array("{not json"), "not valid JSON"),
        (np.array("[1, 2]"), "not a JSON object"),
        (np.array(json.dumps({"format": "something-else"})), "not an mvmpc"),
        (np.array(3.0), "not a JSON string"),
    ],
)
def test_load_bad_metadata(tmp_path: Path, metadata: np.ndarray, match: str) -> None:
    mdl = make_model()
    path = _write_npz(tmp_path / "badmeta.npz", g=mdl.g, gamma=mdl.gamma, metadata=metadata)
    with pytest.raises(ModelFileError, match=match) as exc:
        ImpulseResponseModel.load(path)
    assert "badmeta.npz" in str(exc.value)


def test_load_wrong_version_and_inconsistent(tmp_path: Path) -> None:
    mdl = make_model()
    meta = _meta(mdl)
    meta["format_version"] = 99
    path = _write_npz(tmp_path / "v99.npz", g=mdl.g, gamma=mdl.gamma,
                      metadata=np.array(json.dumps(meta)))
    with pytest.raises(ModelFileError, match="format_version"):
        ImpulseResponseModel.load(path)
    path = _write_npz(tmp_path / "shape.npz", g=mdl.g[:, :2], gamma=mdl.gamma,
                      metadata=np.array(json.dumps(_meta(mdl))))
    with pytest.raises(ModelFileError, match=r"shape\.npz.*invalid model"):
        ImpulseResponseModel.load(path)


def test_load_refuses_pickled_object_arrays(tmp_path: Path) -> None:
    mdl = make_model()
    path = tmp_path / "pickled.npz"
    with open(path, "wb") as fh:
        np.savez(fh, g=mdl.g, gamma=mdl.gamma, metadata=np.array([{"a": 1}], dtype=object))
    with pytest.raises(ModelFileError, match=r"pickled\.npz"):
        ImpulseResponseModel.load(path)
    assert zipfile.is_zipfile(path)


def test_content_hash_ignores_the_creation_time_only(tmp_path: Path) -> None:
    from mvmpc.scenarios.provenance import file_sha256

    a = make_model(created="2026-01-01T00:00:00+00:00")
    b = make_model(created="2026-06-01T12:00:00+00:00")
    pa, pb = a.save(tmp_path / "a.npz"), b.save(tmp_path / "b.npz")
    assert file_sha256(pa) != file_sha256(pb)  # why the files cannot key a sweep's scenarios
    assert a.content_hash() == b.content_hash() == ImpulseResponseModel.load(pb).content_hash()
    g = np.array(a.g)
    g[0, 0, 0] += 1e-12
    assert make_model(g=g).content_hash() != a.content_hash()
    assert make_model(operating_point="1pm").content_hash() != a.content_hash()
    assert make_model(info={"other": 1}).content_hash() != a.content_hash()
