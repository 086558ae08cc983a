"""Generated headers compile under strict gcc flags and hold the sidecar's values."""

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from calib_cli.main import main

STRICT = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-Wconversion", "-Wdouble-promotion",
          "-Wshadow", "-Wstrict-prototypes", "-Wmissing-prototypes"]

PRINTER = r"""
#include <stdio.h>
#include "thesis_van.h"
#include "thesis_van.h" /* include guard */
static void put(const char *tag, const aj_real_t *v, unsigned n) {
    unsigned j;
    printf("%s", tag);
    for (j = 0; j < n; ++j) printf(" %.17g", (double)v[j]);
    printf("\n");
}
static void field(const char *tag, const aj_map_t *m, unsigned offset, unsigned width) {
    unsigned p, j;
    printf("%s", tag);
    for (p = 0; p < m->n_mass * m->n_gear; ++p)
        for (j = 0; j < width; ++j) printf(" %.17g", (double)m->tables[offset + j][p]);
    printf("\n");
}
int main(void) {
    const aj_map_t *m = &thesis_van_empc_map;
    const aj_map_t *q = &thesis_van_lqr_map;
    unsigned p;
    put("mass", m->mass_axis, m->n_mass);
    put("gear_ratio", m->gear_axis, m->n_gear);
    field("A", m, AJ_P_A, 4u); field("B", m, AJ_P_B, 2u); field("F0", m, AJ_P_F0, 2u);
    field("K", m, AJ_P_K, 2u); field("gamma", m, AJ_P_GAMMA, 1u); field("L", m, AJ_P_L, 2u);
    field("K_lqr", q, AJ_P_K, 2u); field("gamma_lqr", q, AJ_P_GAMMA, 1u);
    field("A_lqr", q, AJ_P_A, 4u); field("L_lqr", q, AJ_P_L, 2u); field("F0_lqr", q, AJ_P_F0, 2u);
    field("lash_gain", m, AJ_P_GAMMA + 1u, 1u); field("lash_speed", m, AJ_P_GAMMA + 2u, 1u);
    field("lash_rate", m, AJ_P_GAMMA + 3u, 1u); field("lash_lqr", q, AJ_P_GAMMA + 1u, 3u);
    /* The named [mass][gear] tables are the maps' tables; the two maps share
     * all but the feedback gains (one array each, not a copy). */
    if ((&thesis_van_A00[0][0] != m->tables[AJ_P_A]) || (&thesis_van_K0[0][0] != m->tables[AJ_P_K]) ||
        (&thesis_van_K_lqr1[0][0] != q->tables[AJ_P_K + 1u]) || (&thesis_van_lqr_gamma[0][0] != q->tables[AJ_P_GAMMA]) ||
        (&thesis_van_lash_rate[0][0] != m->tables[AJ_P_LASH_RATE])) return 3;
    for (p = 0; p < AJ_N_TABLES; ++p)
        if ((p != AJ_P_K) && (p != AJ_P_K + 1u) && (p != AJ_P_GAMMA) && (m->tables[p] != q->tables[p])) return 4;
    if ((m->points == NULL) || (q->points == NULL) || (m->points == q->points)) return 5;
    printf("hash %s\n", m->hash);
    printf("scalars %.17g %.17g %.17g %.17g %.17g %u\n", (double)m->ts, (double)m->torque_min,
           (double)m->torque_max, (double)m->K_ff, (double)m->d_min, (unsigned)m->verified);
    return 0;
}
"""


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    out = tmp_path_factory.mktemp("gen")
    assert main(["sweep", "-o", str(out)]) == 0
    (out / "printer.c").write_text(PRINTER)
    return out


def _run_printer(folder: Path, double: bool):
    exe = folder / ("printer_d" if double else "printer_f")
    flags = STRICT + (["-DAJ_REAL_IS_DOUBLE"] if double else [])
    subprocess.run(["gcc", *flags, "-I", str(folder), str(folder / "printer.c"), str(folder / "thesis_van.c"),
                    "-o", str(exe)], check=True, capture_output=True, text=True)
    lines = subprocess.run([str(exe)], check=True, capture_output=True, text=True).stdout.splitlines()
    out = {}
    for line in lines:
        tag, *vals = line.split()
        out[tag] = vals if tag == "hash" else np.array([float(v) for v in vals])
    return out


@pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is required")
@pytest.mark.parametrize("double", [False, True], ids=["float", "double"])
def test_tables_compile_and_match_sidecar(generated, double):
    side = json.loads((generated / "thesis_van.json").read_text())
    got = _run_printer(generated, double)
    cast = (lambda a: np.asarray(a, dtype=np.float64)) if double else (
        lambda a: np.asarray(a, dtype=np.float64).astype(np.float32).astype(np.float64))
    np.testing.assert_array_equal(got["mass"], cast(side["axes"]["mass"]))
    np.testing.assert_array_equal(got["gear_ratio"], cast(side["axes"]["gear_ratio"]))
    for key in ("A", "B", "F0", "K", "gamma", "L", "K_lqr", "lash_gain", "lash_speed", "lash_rate"):
        # Exactly the float32 (or double) nearest the sidecar's float64.
        np.testing.assert_array_equal(got[key], cast(np.ravel(side[key])), err_msg=key)
    np.testing.assert_array_equal(got["gamma_lqr"], -np.ones(got["gamma"].size))
    for key in ("A", "L", "F0"):  # the LQR records share the model and observer
        np.testing.assert_array_equal(got[f"{key}_lqr"], got[key])
    # The traversal law fills the record after gamma (both maps, the LQR one too).
    np.testing.assert_array_equal(got["lash_lqr"], np.column_stack([got["lash_gain"], got["lash_speed"],
                                                                    got["lash_rate"]]).ravel())
    assert got["hash"] == [side["hash"]]
    cfg = side["config"]
    np.testing.assert_array_equal(
        got["scalars"],
        [*cast([cfg["controller"]["ts"], cfg["motor"]["torque_min"], cfg["motor"]["torque_max"],
                cfg["feedforward"]["K_ff"], cfg["feedforward"]["d_min"]]), 1.0],
    )


@pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is required")
def test_two_calibrations_link_into_one_image(generated, tmp_path, default_data, write_config):
    """Prefixed symbols: two maps with different names link together."""
    default_data["name"] = "other_van"
    assert main(["sweep", str(write_config(default_data)), "-o", str(generated)]) == 0
    (tmp_path / "two.c").write_text(
        '#include "thesis_van.h"\n#include "other_van.h"\n'
        "int main(void) { return (int)(thesis_van_empc_map.n_mass - other_van_lqr_map.n_mass); }\n")
    exe = tmp_path / "two"
    subprocess.run(["gcc", *STRICT, "-I", str(generated), str(tmp_path / "two.c"), str(generated / "thesis_van.c"),
                    str(generated / "other_van.c"), "-o", str(exe)], check=True, capture_output=True)
    assert subprocess.run([str(exe)]).returncode == 0


# --- C literals formatted in bulk (codegen.literals.*_array) == one value at a time ---------------

def _edge_values():
    """Float64 values at every edge of both formats: zeros, subnormals of both, float32 limits and
    their neighbours, integers (which need ".0"), and values that round to 9 or 17 digits."""
    f32 = np.finfo(np.float32)
    edges = [0.0, -0.0, 5e-324, -5e-324, 2.2250738585072014e-308, 1e-310, float(f32.smallest_subnormal),
             float(f32.smallest_subnormal) / 2, float(f32.smallest_subnormal) * 0.7, float(f32.tiny), 1e-45,
             float(f32.max), -float(f32.max), float(np.nextafter(f32.max, np.float32(0))), 1.0, -1.0, 2.0, 10.0,
             100.0, 123456789.0, 999999999.0, 999999999.5, 1e9, 16777217.0, 0.1, 1 / 3, 6.5, -8.658, 1e-7, 1e16,
             1e17, 9007199254740993.0, 3.4e38]
    return np.array(edges)


def _random_values(seed, n):
    """Random float64: random bit patterns (every exponent, subnormals) and random decimals."""
    rng = np.random.default_rng(seed)
    bits = rng.integers(0, 2**64, size=n, dtype=np.uint64).view(np.float64)
    bits = bits[np.isfinite(bits)]
    decimals = rng.normal(size=n) * 10.0 ** rng.integers(-40, 40, size=n)
    return np.concatenate([bits, decimals, _edge_values()])


def test_bulk_double_literals_equal_the_per_value_ones():
    from codegen.literals import c_double, c_double_array

    v = _random_values(1, 20000)  # up to 1.8e308
    assert c_double_array(v) == [c_double(x) for x in v]


def test_bulk_float_and_real_literals_equal_the_per_value_ones():
    from codegen.literals import c_float, c_float_array, c_real, c_real_array

    v = _random_values(2, 20000)
    v = v[np.abs(v) <= np.finfo(np.float32).max]  # beyond, both refuse (below)
    assert c_float_array(v) == [c_float(x) for x in v]
    assert c_real_array(v) == [c_real(x) for x in v]
    grid = v[:4800].reshape(10, 30, 16)  # any shape, C order
    assert c_real_array(grid) == [c_real(x) for x in grid.ravel()]
    assert c_real_array(np.array([])) == []


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf, 1e39, -3.5e38])
def test_bulk_literals_refuse_the_first_bad_value_as_the_per_value_ones(bad):
    from codegen.literals import c_double, c_double_array, c_float, c_float_array, c_real, c_real_array

    values = np.array([1.0, -0.0, bad, np.nan, 2.0])
    for bulk, one in ((c_float_array, c_float), (c_real_array, c_real), (c_double_array, c_double)):
        try:
            expected = [one(x) for x in values]
        except ValueError as exc:
            with pytest.raises(ValueError) as got:
                bulk(values)
            assert str(got.value) == str(exc)
        else:
            assert bulk(values) == expected  # c_double writes 1e39
