"""Run-time controllers: the PID with its PV guard, the simple PI, the start-up charge loop."""
