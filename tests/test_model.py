"""The typed model: every array of the workspace's parts has its declared shape, and the
parameter rows hold each named value in its named column."""
from dataclasses import replace

import numpy as np

from taichi_evac import ControllerGains, Scenario, Simulator
from taichi_evac.controllers.herd import HERD, HerdArrays
from taichi_evac.model import (BATCH_ROWS, GAINS, HUMAN, ControlArrays, ModelArrays,
                               OutputArrays, ScratchArrays, StateArrays)


def test_parts_have_their_shapes():
    s = Scenario(humans=70, robots=5, setup="dynamic", grid=20, T=1.0, controller="herd")
    sim = Simulator(s, runs=3, seed=0)
    ws = sim.ws
    parts = (("model", ModelArrays), ("state", StateArrays), ("control", ControlArrays),
             ("outputs", OutputArrays), ("scratch", ScratchArrays), ("herd", HerdArrays))
    assert ws.parts == dict(parts)
    for pname, cls in parts:
        part = getattr(ws, pname)
        assert set(cls.SHAPES) == set(cls.names()), cls.__name__
        for name, spec in cls.SHAPES.items():
            arr = getattr(part, name)
            assert tuple(arr.shape) == ws.info.dims.shape(spec), name
            assert arr.dtype == (np.int32 if name in cls.INT else ws.info.dtype), name
            assert ws.arrays()[name] is arr
    assert ws.info.dims.shape("B*Np") == (3 * 96,)
    # every array of the workspace lives in one typed part, the controller's too (the host
    # keeps its ρ* beside them); none is the workspace's own attribute
    from taichi_evac.simulation import Workspace

    bare = Workspace(replace(s, controller="paper"), 2)
    assert {k for k, v in vars(bare).items() if isinstance(v, np.ndarray)} == {"rho_star_host"}
    assert set(bare.parts) == {"model", "state", "control", "outputs", "scratch", "paper"}
    assert len(bare.arrays()) == len({id(a) for a in bare.arrays().values()})


def test_rows_name_their_columns():
    a = Scenario(gains=ControllerGains(k_u=0.3, k_eta=0.7), human=Scenario().human.__class__(
        friction=0.25))
    b = Scenario()
    t = GAINS.table([a, b])
    assert t.shape == (2, len(GAINS))
    assert t[0, GAINS.k_u] == 0.3 and t[0, GAINS.k_eta] == 0.7
    assert t[1, GAINS.k_u] == b.gains.k_u
    assert HUMAN.table([a])[0, HUMAN.friction] == 0.25
    for rows in (*BATCH_ROWS, GAINS, HERD):
        assert sorted(rows.col) == list(range(len(rows)))
        assert len(set(rows.columns)) == len(rows)
    np.testing.assert_array_equal(HERD.table([b])[0, HERD.evac_radius], b.evac_radius)
