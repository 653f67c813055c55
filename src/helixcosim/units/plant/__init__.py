"""The HelixPlant unit: its pythonfmu slave scripts (``HelixPlant.py``, ``HelixPlant3.py``), the
C-only FMU's sources (``native/``) and the pure physics package :mod:`.helixplant`."""
