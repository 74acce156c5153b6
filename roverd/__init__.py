"""roverd: the adaptive inner-loop control daemon of a 4WD/4WS research rover."""

from roverd import native as _native

# before anything imports a compiled module: its source runs instead if it changed
_native.install()
