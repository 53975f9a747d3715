# First: decide whether the mypyc-compiled modules may load (gcs/native.py: standard
# library only; it must run before any gcs.core module).
from gcs import native as _native

_native.install()
