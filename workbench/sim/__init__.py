"""Simulation: the switched (PWM-level) simulator and its kernel, the averaged closed loop, profiles, frequency response, metrics."""
