"""The live path (above ``safety``; the policy is injected): protocol v4 between the C station and the
window-rate server.

* :mod:`live.protocol`: authenticated datagrams (HMAC-SHA256, session id, replay window), key files.
"""

from .protocol import Receiver, read_key, seal, write_key

__all__ = ["Receiver", "seal", "read_key", "write_key"]
