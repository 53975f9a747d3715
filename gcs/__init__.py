# First: decide whether the mypyc-compiled modules may load (vehicles_sim/native.py:
# standard library only, not the simulator; it must run before any gcs.core module).
import vehicles_sim.native as _native

_native.install()
