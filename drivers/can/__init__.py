"""ODrive "CAN Simple" over python-can: the protocol, an axis client, and simulated axes."""
