"""``calib simulate --mdf4``: traces.mf4 read back with asammdf and with mdfreader equals the CSV files."""

import csv

import numpy as np
import pytest

from calib_cli.main import main
from firmware_sim.outputs.mdf4 import MASTER, SIGNAL_COMMENTS, channel_name
from firmware_sim.closed_loop.simulate import SIGNALS


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim")
    assert main(["simulate", "--scenario", "tip_in_80", "--no-plots", "--mdf4", "-o", str(out)]) == 0
    return out


def _csv(path):
    rows = list(csv.reader(path.open()))
    header = [h.split(" [")[0] for h in rows[0]]
    data = np.array(rows[1:], dtype=float)
    return header, data, rows


def test_every_signal_has_a_comment():
    assert set(SIGNAL_COMMENTS) == set(SIGNALS)


def test_asammdf_reads_every_csv_signal(run):
    from asammdf import MDF

    mdf = MDF(run / "traces.mf4")
    ctls = [g.channel_group.acq_name for g in mdf.groups]
    assert ctls == ["none", "ff", "lqr", "empc", "empc_lash", "impc"]
    assert "scenario tip_in_80" in mdf.header.description and "content hash " in mdf.header.description
    for gi, ctl in enumerate(ctls):
        header, data, rows = _csv(run / f"{ctl}.csv")
        assert header[1:] == list(SIGNALS)
        for k, name in enumerate(header[1:], start=1):
            sig = mdf.get(channel_name(ctl, name), group=gi)
            assert sig.unit == SIGNALS[name] and sig.comment == SIGNAL_COMMENTS[name]
            # the CSV holds %.10g of the same float64: printed the same way they must be equal as text
            assert [f"{v:.10g}" for v in sig.samples] == [r[k] for r in rows[1:]], (ctl, name)
            assert [f"{v:.10g}" for v in sig.timestamps] == [r[0] for r in rows[1:]]
    mdf.close()


def test_channel_names_are_unique_so_a_name_alone_finds_the_channel(run):
    # Every channel, masters included, is <controller>.<signal>: MDF.get(name) needs no group.
    from asammdf import MDF

    mdf = MDF(run / "traces.mf4")
    names = [ch.name for g in mdf.groups for ch in g.channels]
    ctls = [g.channel_group.acq_name for g in mdf.groups]
    assert len(names) == len(set(names)) == len(ctls) * (len(SIGNALS) + 1)
    for gi, ctl in enumerate(ctls):
        assert mdf.groups[gi].channels[0].name == channel_name(ctl, MASTER) == f"{ctl}.time"
        header, data, rows = _csv(run / f"{ctl}.csv")
        sig = mdf.get(f"{ctl}.shaft_torque")  # no group= needed
        assert [f"{v:.10g}" for v in sig.samples] == [r[header.index("shaft_torque")] for r in rows[1:]]
        assert [f"{v:.10g}" for v in mdf.get_master(gi)] == [r[0] for r in rows[1:]]
    mdf.close()


def test_mdfreader_reads_the_same(run):
    import mdfreader

    y = mdfreader.Mdf(str(run / "traces.mf4"))
    masters = list(y.masterChannelList.items())
    ctls = ["none", "ff", "lqr", "empc", "empc_lash", "impc"]
    assert len(masters) == len(ctls)
    for (master, channels), ctl in zip(masters, ctls):
        header, data, rows = _csv(run / f"{ctl}.csv")
        assert master == channel_name(ctl, MASTER)
        t = np.asarray(y.get_channel_data(master), dtype=float)
        assert [f"{v:.10g}" for v in t] == [r[0] for r in rows[1:]]
        for k, name in enumerate(header[1:], start=1):
            chan = channel_name(ctl, name)  # unique: mdfreader keeps the name as written
            assert chan in channels
            vals = np.asarray(y.get_channel_data(chan), dtype=float)
            assert [f"{v:.10g}" for v in vals] == [r[k] for r in rows[1:]], (ctl, name)
            assert y.get_channel_unit(chan) == SIGNALS[name]
            assert y.get_channel_desc(chan) == SIGNAL_COMMENTS[name]


def test_traces_are_deterministic(run, tmp_path):
    assert main(["simulate", "--scenario", "tip_in_80", "--controller", "ff", "--no-plots", "--mdf4", "-o",
                 str(tmp_path / "a")]) == 0
    assert main(["simulate", "--scenario", "tip_in_80", "--controller", "ff", "--no-plots", "--mdf4", "-o",
                 str(tmp_path / "b")]) == 0
    assert (tmp_path / "a" / "traces.mf4").read_bytes() == (tmp_path / "b" / "traces.mf4").read_bytes()


def test_without_the_flag_no_traces(tmp_path):
    assert main(["simulate", "--scenario", "tip_in_80", "--controller", "ff", "--no-plots", "-o",
                 str(tmp_path / "a")]) == 0
    assert not (tmp_path / "a" / "traces.mf4").exists()
