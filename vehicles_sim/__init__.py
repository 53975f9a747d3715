# First: decide whether the mypyc-compiled modules may load (gcs/native.py; the
# decision is made once per process, whichever package is imported first).
from gcs import native as _native

_native.install()
