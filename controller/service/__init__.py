"""motiond: the service that owns the bus and the loop, and its Unix-socket API."""
