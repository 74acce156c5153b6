"""The tick and what it owns: the rover, its timing, modes and failsafes, the navigation
intake and its plausibility check, who may command, and what each command does.

It imports the controller (:mod:`roverd.control`) and the flight log's recorder
(:mod:`roverd.log`); it talks to devices and the ground only through the interfaces of
:mod:`roverd.loop.ports`, which the daemon fills with the real ones.
"""
