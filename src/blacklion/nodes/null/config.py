"""Config of the null node, as its model (blacklion.models)."""

from blacklion.models import Table, key


class Config(Table):
    payload_bytes: int = key("size of the blob published each tick", 64)
    publish: str = key('message name to publish ("" = "<node>.out")', "")
    subscribe: list = key("message names to receive", [], items=str)
