"""Big result arrays: backed by small pages, and handed to python-control without a copy.

A swarm run returns its states and outputs at every output instant: 18 n + 12 n values
at 121 instants, 87 MB at n = 3000. Two costs of those arrays are not arithmetic:

* numpy advises the kernel to back every array of 4 MiB or more with transparent huge
  pages (``madvise(MADV_HUGEPAGE)``). On a virtual machine whose balloon hands free
  memory back to the host (free page reporting: Firecracker, many cloud VMs), the
  first touch of such a page makes the host back 2 MiB at once, an order of
  magnitude more system time per MB than small pages (docs/benchmarks.md). A result array is written once, row block by row block, and read by the
  caller: it gains nothing from huge pages. :func:`empty` asks for small ones.
* ``ct.TimeResponseData`` copies each array it is given (``np.array``): one more fresh
  87 MB at n = 3000. :class:`Handover` gives it an array nobody else holds, through the
  array protocol, so that its copy is the array itself.

On a machine where huge pages cost nothing extra the first two cost about the same
either way (one pass over fresh memory); elsewhere the difference is most of a swarm
run's system time.
"""

from __future__ import annotations

import ctypes
import mmap
import sys

import numpy as np

HUGE_ADVICE_BYTES = 4 * 2**20
"""Size from which numpy advises huge pages (``NPY_HUGEPAGE_THRESHOLD``, 4 MiB)."""

_PAGE = mmap.PAGESIZE
_NOHUGEPAGE = getattr(mmap, "MADV_NOHUGEPAGE", None)
_madvise = None
if sys.platform.startswith("linux") and _NOHUGEPAGE is not None:  # pragma: no branch
    try:
        _madvise = ctypes.CDLL(None, use_errno=True).madvise
        _madvise.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
        _madvise.restype = ctypes.c_int
    except (OSError, AttributeError):  # pragma: no cover - no libc madvise
        _madvise = None


def empty(shape) -> np.ndarray:
    """``np.empty(shape)`` (float64, C order), backed by small pages when it is big.

    Parameters
    ----------
    shape : tuple of int
        The array's shape.

    Returns
    -------
    numpy.ndarray
        Uninitialised. From :data:`HUGE_ADVICE_BYTES` on (Linux), its whole pages are
        advised ``MADV_NOHUGEPAGE`` before anything touches them, which undoes numpy's
        huge-page advice for this array only; elsewhere a plain ``np.empty``.
    """
    array = np.empty(shape)
    if _madvise is not None and array.nbytes >= HUGE_ADVICE_BYTES:
        start = -(-array.ctypes.data // _PAGE) * _PAGE  # the whole pages inside the array
        stop = (array.ctypes.data + array.nbytes) // _PAGE * _PAGE
        _madvise(start, stop - start, _NOHUGEPAGE)  # advice only: a refusal changes nothing
    return array


class Handover:
    """An array handed to a consumer that copies what it is given, without the copy.

    ``np.array(Handover(a))`` (what ``ct.TimeResponseData`` does with its states and
    outputs) is ``a`` itself the first time: the array protocol's ``copy=True`` is
    answered with an array that no one else holds, which is what a copy is. Any later
    conversion gets a real copy, so the consumer's array is never shared.

    Parameters
    ----------
    array : numpy.ndarray
        An array the caller made and drops after the handover.
    """

    __slots__ = ("_array", "_given")

    def __init__(self, array: np.ndarray):
        self._array = array
        self._given = False

    @property
    def shape(self) -> tuple:
        """The array's shape (for a consumer that asks before converting)."""
        return self._array.shape

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        """The array itself the first time (no copy), a copy afterwards.

        Parameters
        ----------
        dtype : numpy.dtype, optional
            The type asked for (a conversion is a new array anyway).
        copy : bool, optional
            numpy's request; ``False`` (a view wanted) is refused after the handover.

        Returns
        -------
        numpy.ndarray
            The array, or its copy after the first call.
        """
        array = self._array if dtype is None else self._array.astype(dtype, copy=False)
        if not self._given and array is self._array:
            self._given = True
            return array
        if copy is False:
            raise ValueError("a handed-over array cannot be shared without a copy")
        return np.array(array, copy=True)
