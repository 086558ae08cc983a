"""The map record field table (calib/map_record.py) and what is generated from it.

The table is the one definition of the record layout; these tests check
that it is a layout (fields tile the record, padding is zero), that the
records hold what the sidecar and the controller encoding say, that the C
header states the table, and that a layout change comes with a new loop ABI
version.
"""

import hashlib
import re
from pathlib import Path

import numpy as np
import pytest

from calib.map_dataset import TABLE_KEYS
from calib.map_record import FIELD, POINT_LEN, RECORD_FIELDS, RECORD_USED, pack_records
from codegen.epk import loop_abi_version
from codegen.render import render_map
from codegen.sidecar import load_sidecar

REPO = Path(__file__).resolve().parents[1]
SIDECAR = REPO / "maps" / "thesis_van.json"

#: Fingerprint of the record layout each loop ABI version was released with.
#: A failure here means the field table changed: bump AJ_ABI_VERSION
#: (firmware_sim/ecu/c/aj_loop.h) and add the new version's fingerprint.
# ABI 5 (issue 22) keeps the record and changes aj_map_t (lash scalars) and aj_ctx_t (lash state).
# ABI 6 (issue 25) keeps the record and changes aj_map_t (contiguous tables, the records in RAM).
LAYOUT_BY_ABI = {3: "be7cbb18d003f961", 4: "3436bdce2ddcc54e", 5: "3436bdce2ddcc54e", 6: "3436bdce2ddcc54e"}


def _fingerprint() -> str:
    text = ";".join(f"{f.name}:{f.offset}:{f.shape}" for f in RECORD_FIELDS) + f";{POINT_LEN}"
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def test_fields_tile_the_record():
    covered = [i for f in RECORD_FIELDS for i in range(f.offset, f.offset + f.length)]
    assert covered == list(range(RECORD_USED)) and RECORD_USED <= POINT_LEN
    assert len({f.name.upper() for f in RECORD_FIELDS}) == len(RECORD_FIELDS)  # one AJ_P_ macro each
    assert all(len(f.components) == f.length for f in RECORD_FIELDS)
    # every field is read from a design table of the sidecar
    assert {f.table for f in RECORD_FIELDS} <= set(TABLE_KEYS)


def test_layout_change_bumps_the_abi_version():
    abi = loop_abi_version()
    assert LAYOUT_BY_ABI.get(abi) == _fingerprint(), (
        f"record layout {_fingerprint()} is not the one of loop ABI {abi}: bump AJ_ABI_VERSION with the table")


@pytest.mark.parametrize("kind", ["empc", "lqr"])
def test_records_hold_the_sidecar_tables(kind):
    """Record by record, field by field, against the sidecar's arrays and the
    encoding written out here: an LQR record holds K_lqr and gamma = -1."""
    ds = load_sidecar(SIDECAR)
    rec = pack_records(ds.tables(kind))
    n_mass, n_gear = ds.gamma.shape
    assert rec.shape == (n_mass, n_gear, POINT_LEN)
    expected = {"A": ds.A, "B": ds.B, "F0": ds.F0, "L": ds.L,
                "K": ds.K if kind == "empc" else ds.K_lqr,
                "gamma": ds.gamma if kind == "empc" else np.full(ds.gamma.shape, -1.0),
                "lash_gain": ds.lash_gain, "lash_speed": ds.lash_speed, "lash_rate": ds.lash_rate}
    assert set(expected) == set(FIELD)
    for name, table in expected.items():
        np.testing.assert_array_equal(rec[..., FIELD[name].index], table.reshape(rec[..., FIELD[name].index].shape),
                                      err_msg=name)
    assert not rec[..., RECORD_USED:].any()
    np.testing.assert_array_equal(pack_records(ds.tables(kind), pad=False), rec[..., :RECORD_USED])


def test_generated_header_states_the_table():
    header = render_map(load_sidecar(SIDECAR))["aj_record.h"].decode()
    defines = dict(re.findall(r"^#define (AJ_\w+) (\d+)u$", header, re.M))
    assert defines == {"AJ_POINT_LEN": str(POINT_LEN), "AJ_N_TABLES": str(RECORD_USED),
                       **{f"AJ_P_{f.name.upper()}": str(f.offset) for f in RECORD_FIELDS}}
    assert (REPO / "maps" / "aj_record.h").read_text() == header
