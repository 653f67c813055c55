"""One FMI 2 co-simulation instance driven by fmpy's low-level API, its log messages kept (the
tangent tests of the three FMUs share it)."""
from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from fmpy import calloc, extract, free, read_model_description
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)


class FmuInstance:
    """Instantiate the extracted FMU ``unzip`` as ``name``, enter initialisation, set ``start``
    (by each variable's type) and, with ``initialise``, leave initialisation.  ``messages`` holds
    (status, text) of every log call; ``texts`` the texts."""

    def __init__(self, unzip: Path, start: dict, name: str = "unit", initialise: bool = True) -> None:
        md = read_model_description(str(unzip))
        self.vr = {v.name: v for v in md.modelVariables}
        self.messages: list[tuple[int, str]] = []
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=str(unzip),
                             modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        cb = fmi2CallbackFunctions()
        self._logger = fmi2CallbackLoggerTYPE(
            lambda env, inst, status, cat, msg: self.messages.append((status, msg.decode())))
        cb.logger = self._logger
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self._cb = cb
        self.fmu.instantiate(callbacks=cb, loggingOn=True)
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        for n, value in start.items():
            var = self.vr[n]
            ref = [var.valueReference]
            {"String": lambda: self.fmu.setString(ref, [value]),
             "Integer": lambda: self.fmu.setInteger(ref, [int(value)]),
             "Boolean": lambda: self.fmu.setBoolean(ref, [bool(value)]),
             "Real": lambda: self.fmu.setReal(ref, [float(value)])}[var.type]()
        if initialise:
            self.fmu.exitInitializationMode()

    @property
    def texts(self) -> list[str]:
        return [m for _, m in self.messages]

    def set(self, values: dict) -> None:
        self.fmu.setReal([self.vr[n].valueReference for n in values], list(values.values()))

    def get(self, names) -> list[float]:
        return self.fmu.getReal([self.vr[n].valueReference for n in names])

    def close(self) -> None:
        self.fmu.terminate()
        self.fmu.freeInstance()


def unzip_fixture(model: str):
    """A module-scoped fixture ``unzip``: the built ``model`` FMU extracted once (removed after)."""
    @pytest.fixture(scope="module")
    def unzip(fmu_path, tmp_path_factory):
        path = extract(str(fmu_path(model)), str(tmp_path_factory.mktemp(f"{model}_unzip")))
        yield Path(path)
        shutil.rmtree(path, ignore_errors=True)
    return unzip
