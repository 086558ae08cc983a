"""The map dataset and its one sidecar reader; the ECU-loop interface."""

import json
from pathlib import Path

import numpy as np
import pytest

from calib.controllers import LQR_GAMMA
from calib.errors import ConfigError
from codegen.render import render_map
from codegen.serialize import content_hash
from codegen.sidecar import load_sidecar
from firmware_sim.ecu.ecu_loop import EcuLoop
from firmware_sim.peers.impc import ImplicitMpcLoop
from firmware_sim.ecu.spec_loop import SpecLoop

REPO = Path(__file__).resolve().parents[1]
SIDECAR = REPO / "maps" / "thesis_van.json"


def test_sidecar_round_trip_renders_the_same_files():
    """Read back and rendered again, the repository's map gives its own bytes."""
    ds = load_sidecar(SIDECAR)
    assert ds.hash == json.loads(SIDECAR.read_text())["hash"]
    for name, data in render_map(ds).items():
        assert data == (REPO / "maps" / name).read_bytes(), name


def test_tables_per_controller():
    ds = load_sidecar(SIDECAR)
    lqr, empc = ds.tables("lqr"), ds.tables("empc")
    np.testing.assert_array_equal(lqr.K, ds.K_lqr)
    assert np.all(lqr.gamma == LQR_GAMMA) and LQR_GAMMA == -1.0
    np.testing.assert_array_equal(empc.K, ds.K)
    np.testing.assert_array_equal(empc.gamma, ds.gamma)
    for ctl in ("none", "ff", "impc"):
        np.testing.assert_array_equal(ds.tables(ctl).K, ds.K)


def _write(tmp_path, side, rehash=True):
    if rehash:
        side["hash"] = content_hash(side)
    path = tmp_path / "m.json"
    path.write_text(json.dumps(side))
    return path


@pytest.mark.parametrize("edit,msg", [
    (lambda s: s["K"].pop(), "K has shape"),
    (lambda s: s["axes"].update(mass=s["axes"]["mass"][::-1]), "axes.mass must hold at least 2 strictly increasing"),
    (lambda s: s["scalars"].pop("d_min"), "scalars: missing d_min"),
    (lambda s: s.pop("verification"), "missing verification"),
    (lambda s: s["gamma"][0].__setitem__(0, "x"), "gamma is not an array of numbers"),
])
def test_malformed_sidecar_named(tmp_path, edit, msg):
    side = json.loads(SIDECAR.read_text())
    edit(side)
    with pytest.raises(ConfigError, match=msg):
        load_sidecar(_write(tmp_path, side))


def test_nan_in_a_sidecar_is_refused(tmp_path):
    text = SIDECAR.read_text().replace(str(json.loads(SIDECAR.read_text())["gamma"][0][0]), "NaN", 1)
    path = tmp_path / "nan.json"
    path.write_text(text)
    with pytest.raises(ConfigError, match="NaN is not a number a sidecar can hold"):
        load_sidecar(path)


def test_every_loop_implements_the_interface(default_config):
    ds = load_sidecar(SIDECAR)
    c = default_config.controller
    loops = [SpecLoop(ds.tables("empc")), ImplicitMpcLoop(ds.tables("impc"), "impc", c.Np, c.Nc, c.Q, c.R)]
    assert all(isinstance(loop, EcuLoop) for loop in loops)
    assert not isinstance(object(), EcuLoop)


def test_to_plain_of_float_arrays_is_the_element_by_element_conversion():
    """codegen.serialize.to_plain converts float arrays with NumPy: the same lists, and the
    same message (the key path of the first NaN or Inf in C order) as element by element."""
    import math

    from codegen.serialize import to_plain

    def by_element(obj, where=""):
        if isinstance(obj, np.ndarray):
            return by_element(obj.tolist(), where)
        if isinstance(obj, list):
            return [by_element(v, f"{where}[{i}]") for i, v in enumerate(obj)]
        if not math.isfinite(obj):
            raise ValueError(f"{where} is {obj!r}: NaN and Inf are never written")
        return obj

    rng = np.random.default_rng(4)
    for shape in [(), (3,), (4, 5), (2, 3, 4), (0, 2)]:
        a = rng.normal(size=shape)
        assert to_plain({"K": a}) == {"K": by_element(a, "K")}
        if a.size:
            for bad in (np.nan, -np.inf):
                b = a.copy()
                b.flat[rng.integers(a.size)] = bad
                b.flat[-1] = np.inf
                with pytest.raises(ValueError) as ours:
                    to_plain({"K": b})
                with pytest.raises(ValueError) as ref:
                    by_element(b, "K")
                assert str(ours.value) == str(ref.value)
    assert to_plain(np.array([1, 2], dtype=np.int64)) == [1, 2] and to_plain(np.array([True])) == [True]
