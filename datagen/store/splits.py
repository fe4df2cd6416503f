"""The dataset's splits: every scene, and so every problem of it, is in one (:func:`datagen.store.dataset.scene_split`).

Apart from the store format so that command lines can list the splits in ``--help`` without
importing numpy (``seeder-bench`` sets its thread variables after its module is imported:
:mod:`datagen.runtime.threads`).
"""

SPLITS = ("train", "val", "test")
# What a ``--split`` that reads problems accepts (benchmark cases, export): one split or every problem.
SPLIT_OR_ALL = (*SPLITS, "all")
