"""Training of the learned default tool models (depth estimator, the two pointers) on our renders.

``data`` reads a generated split (RGB, metric depth, instance masks, referring expressions), ``loop``
is the one resumable training loop (tqdm, checkpoints, JSONL log), ``common`` what both trainers share around
it (input normalisation, step budget, mirror augmentation, metrics tail), ``depth`` and ``pointing`` hold the
networks, their training entry points and their accuracy measurement. Importing this package is cheap:
torch loads with the submodules.
"""

__all__ = ["evaluate_depth_model", "evaluate_pointer", "train_depth_model", "train_pointer"]


def __getattr__(name: str):
    import importlib

    modules = {
        "train_depth_model": "depth",
        "evaluate_depth_model": "depth",
        "train_pointer": "pointing",
        "evaluate_pointer": "pointing",
    }
    if name not in modules:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f".{modules[name]}", __name__), name)
