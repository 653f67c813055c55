"""The plant's C kernels as a compiled shared library of the package (everything else is in
pyproject.toml).  It is an extension module without Python API: helixcosim.units.plant.helixplant.kernels
loads it with ctypes, and each HelixPlant FMU carries a copy."""
from setuptools import Extension, setup

setup(ext_modules=[Extension(
    "helixcosim.units.plant.helixplant._libhelixplant",
    sources=["src/helixcosim/units/plant/helixplant/csrc/helixplant_kernels.c"],
    depends=["src/helixcosim/units/plant/helixplant/csrc/helixplant_kernels.h"],
    # C99; no contraction into fused multiply-adds, so every machine rounds alike
    extra_compile_args=["-std=c99", "-ffp-contract=off"],
    libraries=["m"],
)])
