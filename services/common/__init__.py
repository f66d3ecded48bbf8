"""Code shared by every service: the bus layer, the goal protocol, the router, logging."""
