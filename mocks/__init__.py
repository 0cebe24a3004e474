"""Simulated devices and scene renderers: library code for the demo, the tests
and rehearsals on the line PC.  Each emulator speaks the real protocol."""
