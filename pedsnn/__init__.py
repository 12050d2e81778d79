"""pedsnn: pedestrian crossing intent from event-camera data with a convolutional spiking network."""

__version__ = "0.1.0"
