"""FFB6D-8OBB network blocks.

``FFB6D(FFB6DConfig.full() | FFB6DConfig.tiny())`` is the network; its blocks live in
:mod:`.resnet`, :mod:`.psp`, :mod:`.randla`, :mod:`.fusion`, :mod:`.heads`, and the
neighbour search in :mod:`.neighbors`.
"""

from posenet.network.ffb6d import FFB6D, FFB6DConfig

__all__ = ["FFB6D", "FFB6DConfig"]
