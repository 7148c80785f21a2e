"""The neural-network controller: network and weights, controller, training, anchors, analysis."""
