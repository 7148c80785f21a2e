"""The plant model: model files, PV module, converter topology, averaged model, operating points, linearisation."""
