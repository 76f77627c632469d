"""`lfg gibson import`: SemExp's info pickle to the sim's maps, without running anything the pickle asks for."""

from __future__ import annotations

import bz2
import os
import pickle

import numpy as np
import pytest

from lab.cli import main
from lab.gibson_import import GibsonImportError, import_semexp_info
from services.sim.worlds import load_world
from tests.unit.test_gibson import synthetic_sem_map


def _write_info(path, info) -> None:
    with bz2.open(path, "wb") as f:
        pickle.dump(info, f)


def test_semexp_maps_become_maps_the_sim_loads(tmp_path, capsys):
    sem_map = synthetic_sem_map().astype(np.float32)  # SemExp keeps them as floats
    info = {"Synthville": {0: {"floor_height": np.float64(0.1), "sem_map": sem_map,
                               "origin": np.array([-100.0, -200.0])}},
            "Twofloors": {0: {"floor_height": 0.0, "sem_map": sem_map, "origin": np.array([0.0, 0.0])},
                          1: {"floor_height": 3.0, "sem_map": sem_map, "origin": np.array([0.0, 0.0])}}}
    _write_info(tmp_path / "val_info.pbz2", info)
    assert main(["gibson", "import", str(tmp_path / "val_info.pbz2"), "--out", str(tmp_path / "maps")]) == 0
    assert "3 maps in" in capsys.readouterr().out
    assert sorted(p.name for p in (tmp_path / "maps").iterdir()) == ["Synthville.npz", "Twofloors-f0.npz",
                                                                    "Twofloors-f1.npz"]
    name, world, _ = load_world("gibson", "Synthville", 0, tmp_path / "maps")
    direct = np.load(tmp_path / "maps" / "Synthville.npz")
    assert name == "Synthville" and direct["sem_map"].dtype == np.uint8
    assert np.array_equal(direct["sem_map"], synthetic_sem_map() > 0) and list(direct["origin_cm"]) == [-100, -200]
    assert len(world.instances) > 1


class _Exploit:
    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


def test_a_pickle_that_asks_to_run_code_is_refused_and_nothing_runs(tmp_path):
    marker = tmp_path / "pwned"
    _write_info(tmp_path / "evil.pbz2", {"Synthville": {0: {"sem_map": _Exploit(str(marker)), "origin": [0, 0]}}})
    with pytest.raises(GibsonImportError, match="asks to build posix.system|asks to build os.system"):
        import_semexp_info(tmp_path / "evil.pbz2", tmp_path / "maps")
    assert not marker.exists()


def test_files_that_are_not_semexp_maps_are_refused_in_one_line(tmp_path, monkeypatch):
    (tmp_path / "junk.pbz2").write_bytes(b"not bz2 at all")
    with pytest.raises(GibsonImportError, match="not a bz2 pickle"):
        import_semexp_info(tmp_path / "junk.pbz2", tmp_path / "maps")
    _write_info(tmp_path / "flat.pbz2", {"Synthville": {0: {"sem_map": np.zeros((3, 4, 4)), "origin": [0, 0]}}})
    with pytest.raises(GibsonImportError, match=r"Synthville floor 0: sem_map must be \[16, H, W\]"):
        import_semexp_info(tmp_path / "flat.pbz2", tmp_path / "maps")
    import lab.gibson_import as gi

    monkeypatch.setattr(gi, "MAX_UNPACKED_BYTES", 1000)
    _write_info(tmp_path / "big.pbz2", {"Synthville": {0: {"sem_map": np.zeros((16, 100, 100)), "origin": [0, 0]}}})
    with pytest.raises(GibsonImportError, match="once unpacked"):
        import_semexp_info(tmp_path / "big.pbz2", tmp_path / "maps")
