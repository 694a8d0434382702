"""The plant: linear and stepper models, the forearm load, signals, and `simulate`."""
