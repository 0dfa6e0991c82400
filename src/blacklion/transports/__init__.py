"""Transports: how a node's bytes reach the controller (docs/transports.md).

``tcp`` and ``ipc`` are ZeroMQ endpoints for every socket; ``unix`` is ZeroMQ ipc for the data
plane with the control link on a plain Unix stream socket (``transports.unix``), for nodes on the
controller's machine. The protocol above is the same on all three.
"""

TRANSPORTS = ("tcp", "ipc", "unix")
