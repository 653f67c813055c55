"""The build stamp decides what `helixcosim build` and the runs rebuild."""
from __future__ import annotations

import json
import shutil
import zipfile
from pathlib import Path

from helixcosim.cosim.build import FMUS, STAMP_FILE, build_all, fmu_stamp, stale, up_to_date


def _restamp(src: Path, dst: Path, digest: str) -> None:
    """A copy of ``src`` whose recorded build stamp is ``digest``."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == f"resources/{STAMP_FILE}":
                doc = json.loads(data)
                doc["sources_sha256"] = digest
                data = json.dumps(doc).encode()
            zout.writestr(item, data)


def test_fresh_fmus_are_up_to_date_and_others_stale(fmu_path, tmp_path):
    built = {m: fmu_path(m) for m in FMUS}
    folder = built["Tracker"].parent
    assert stale(folder) == []
    assert all(fmu_stamp(p) == FMUS[m].stamp() for m, p in built.items())
    shutil.copy2(built["Tracker"], tmp_path / "Tracker.fmu")
    shutil.copy2(built["HelixPlantNative"], tmp_path / "HelixPlantNative.fmu")
    _restamp(built["HelixPlant"], tmp_path / "HelixPlant.fmu", "0" * 64)
    (tmp_path / "RpmActuator.fmu").write_bytes(b"not a zip")
    assert not up_to_date(FMUS["HelixPlant"], tmp_path / "HelixPlant.fmu")
    assert fmu_stamp(tmp_path / "RpmActuator.fmu") is None
    assert [s.model for s in stale(tmp_path)] == ["HelixPlant", "RpmActuator"]
    # build_all builds only what is stale, and says which
    done = build_all(tmp_path, ["Tracker"])
    assert done == [(tmp_path / "Tracker.fmu", False)]
