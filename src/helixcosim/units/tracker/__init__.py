"""The Tracker unit: its pythonfmu slave scripts and the pure physics package :mod:`.camtracker`."""
