"""Transports: how a node's bytes reach the controller (docs/transports.md).

``tcp`` and ``ipc`` are ZeroMQ endpoints for every socket; ``unix`` is ZeroMQ ipc for the data
plane with the control link on a plain Unix stream socket (``transports.unix``), for nodes on the
controller's machine. The protocol above is the same on all three.
"""

TRANSPORTS = ("tcp", "ipc", "unix")

#: the identities the controller's own link servers give their peers (libzmq's ROUTER makes
#: 5-byte b"\0..." ones): unix links (``unix.py``) and ZMTP links over tcp/ipc (``zmtp.py``)
UNIX_IDENTITY = b"unix:"
ZMTP_IDENTITY = b"zmtp:"
STREAM_IDENTITIES = (UNIX_IDENTITY, ZMTP_IDENTITY)
