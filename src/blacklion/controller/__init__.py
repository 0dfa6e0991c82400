"""The central controller: binds every endpoint, brokers data, drives the ticks."""

__all__ = ["Controller", "Endpoints"]


def __getattr__(name: str):
    """``Controller`` and ``Endpoints`` on first use: ``blacklion ctl``'s arguments come from
    this package (``controller.ctl``), and every ``blacklion`` command, each node process
    included, builds them; the controller's loop, rules and scenario loader stay unloaded."""
    if name in __all__:
        from blacklion.controller import loop

        return getattr(loop, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
