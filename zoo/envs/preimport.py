"""Process environment the simulator stack reads when it is imported; import this module first.

robosuite and MuJoCo read these variables once, at import time, so setting them later has no
effect:

* ``MUJOCO_GL`` picks MuJoCo's OpenGL backend (``mujoco`` and robosuite's ``binding_utils``
  choose their offscreen render context from it when imported). The default ``egl`` renders
  headless (no display); a value the caller already set wins.
* ``NUMBA_CACHE_DIR``: numba reads it when imported (by robosuite, which compiles its transform
  utilities with ``cache=True``); the cache goes to ``~/.cache/zoo/numba`` rather than next to
  the installed package, which may be read-only.

The modules that import robosuite or MuJoCo (:mod:`zoo.envs.scene`, :mod:`zoo.envs.task`,
:mod:`zoo.envs.peg_insertion`) import this one before them, in an import block of its own.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault(
    "NUMBA_CACHE_DIR", os.path.join(os.path.expanduser("~"), ".cache", "zoo", "numba")
)
