"""zoo: crossmodal compensation of corrupted sensors (Lee et al., ICRA 2021) as a Lightning model zoo."""

__version__ = "0.1.0"


def load_model(path, map_location="cpu"):
    """Any zoo model from a checkpoint path, in eval mode (see :func:`zoo.models.load_model`)."""
    from zoo.models.registry import load_model as _load

    return _load(path, map_location=map_location)


def list_models() -> list[str]:
    """Valid ``model=`` names."""
    from zoo.models.registry import list_models as _list

    return _list()


__all__ = ["__version__", "load_model", "list_models"]
