"""Controllers to C: the emitter, the software-in-the-loop wrapper, the build helpers."""
