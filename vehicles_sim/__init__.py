# First: decide whether the mypyc-compiled modules may load (vehicles_sim/native.py).
from vehicles_sim import native as _native

_native.install()
