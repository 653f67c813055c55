"""The FMI 2.0 co-simulation lifecycle phases of a slave, and what each lifecycle call expects.

The vocabulary of :class:`~.slave.TableSlave`'s state machine (its transitions are its methods);
also the rounding allowed between the end of one step and the start of the next.
"""
from __future__ import annotations

__all__ = ["INSTANTIATED", "INITIALISATION_MODE", "INITIALISED", "TERMINATED", "EXPECTED", "TIME_RTOL"]

# Lifecycle phases (FMI 2.0 co-simulation).  A refused call or a failed step also sets the
# instance's error flag (``TableSlave.failed``), orthogonal to the phase.
INSTANTIATED = "instantiated"
INITIALISATION_MODE = "initialisation mode"
INITIALISED = "initialised"
TERMINATED = "terminated"

#: what each lifecycle call expects, for the refusal messages
EXPECTED = {
    "fmi2SetupExperiment": f"state '{INSTANTIATED}' (after fmi2Instantiate or fmi2Reset, before "
                           "fmi2EnterInitializationMode)",
    "fmi2EnterInitializationMode": f"state '{INSTANTIATED}' (once, after fmi2Instantiate or fmi2Reset)",
    "fmi2ExitInitializationMode": f"state '{INITIALISATION_MODE}' (once, after "
                                  "fmi2EnterInitializationMode)",
    "fmi2DoStep": f"state '{INITIALISED}' (after fmi2ExitInitializationMode, before fmi2Terminate)",
    "fmi2Terminate": f"state '{INITIALISED}' (after fmi2ExitInitializationMode, once)",
}

#: |currentCommunicationPoint - end of the previous step| allowed, relative to the times and steps
#: involved: a host's t_k + h_k and its t_{k+1} differ by rounding only (a few 1e-16 relative)
TIME_RTOL = 1e-9
