"""One module per device: a pure wire codec, a driver that owns the port, its errors."""
