"""The RpmActuator unit: its pythonfmu slave scripts and the pure physics package :mod:`.rpmactuator`."""
