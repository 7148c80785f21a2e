"""The circuit in SPICE: netlist export, ngspice batch runs and its shared library."""
