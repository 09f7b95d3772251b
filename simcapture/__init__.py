"""simcapture: capture simulator."""
