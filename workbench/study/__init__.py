"""Verification studies: scenarios, the closed-loop harness, the controller registry, co-simulation, acceptance."""
