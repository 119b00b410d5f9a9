"""The plant FMU's state in one descriptor: a ``bytearray`` the model and the launcher's C fast path share.

Everything that determines the future (mode, time, the two buffers ``z = [y, v, u, d, 1]``,
the parameters) lives in :class:`Descriptor`, laid out as ``fmu_kit/launcher/launcher.h``
reads it. An entry point changes a staged copy (:class:`Staged`) and commits it with one
slice assignment at its end, so a ``KeyboardInterrupt`` that arrives during the call leaves
no trace. Standard library only (imported flat inside the FMU, beside ``cable_fmu.py``).
"""
import math
import struct

from cable_core import ROWS, WIDTH
from fmi_modes import ALLOWED, INPUT_MODES

MAGIC, VERSION = 0x314C4243, 1  # "CBL1"
GUARD = 128  # bytes at the end of the descriptor that nothing reads or writes

# magic size version n n_vr max_keys off_state off_keys off_phi off_vr interrupted (pad)
HEADER = struct.Struct("<12I")
# the state block's head: commits mode flags current time tolerance; z and the parameters follow
STATE_HEAD = struct.Struct("<4I2d")
# the alias table: how many raw step sizes phi is valid for (pad), then that many doubles
KEYS_HEAD = struct.Struct("<2I")
MAX_KEYS = 8
# value-reference table entry: vr, position in a buffer z (INPUT_BIT: an input, set in both)
VR_ENTRY = struct.Struct("<2I")
INPUT_BIT = 1 << 31
# flags the launcher's fast path reads, derived from the table
STEPPING_FLAG, INPUTS_FLAG = 1, 2
# the parameters in the state block, before the start values
PARAMETERS = ("m_c", "k", "g", "c")

# entry points the launcher guards against interrupts: what each returns if interrupted
# before its commit (per_item: one such value per requested value reference, as pythonfmu
# reads a list), and if interrupted after it
GUARDED = (("setup_experiment", None, False, None), ("enter_initialization_mode", None, False, None),
           ("exit_initialization_mode", None, False, None), ("do_step", False, False, True),
           ("terminate", None, False, None), ("get_real", math.nan, True, None),
           ("get_integer", 0, True, None), ("get_boolean", False, True, None), ("get_string", "", True, None),
           ("set_real", None, False, None), ("set_integer", None, False, None),
           ("set_boolean", None, False, None), ("set_string", None, False, None),
           ("_get_fmu_state", None, False, None), ("_set_fmu_state", None, False, None))


def _doubles(values):
    """``values`` as a buffer of doubles, to assign to a slice of a descriptor view."""
    return memoryview(struct.pack(f"<{len(values)}d", *values)).cast("d")


def flags_of(mode):
    """The fast path's flags in ``mode``: may it step (fmi2DoStep), may it take inputs (fmi2SetReal)."""
    return (STEPPING_FLAG if mode in ALLOWED["fmi2DoStep"] else 0) | (INPUTS_FLAG if mode in INPUT_MODES else 0)


class Staged:
    """A copy of the descriptor's state block, changed freely and then committed at once."""

    def __init__(self, raw, width):
        self.raw = raw
        self.d = memoryview(raw).cast("d")
        self.commits, self.mode, self.flags, self.current, self.time, self.tolerance = STATE_HEAD.unpack_from(raw)
        self.width = width
        self.z0 = STATE_HEAD.size // 8  # where buffer 0 starts, in doubles
        self.par0 = self.z0 + 2 * width  # where the parameters start

    def z(self, b):
        """Buffer ``b`` (0 or 1) as a view of doubles."""
        start = self.z0 + b * self.width
        return self.d[start:start + self.width]

    def set_mode(self, mode):
        self.mode, self.flags = mode, flags_of(mode)


class Descriptor:
    """The model's state and the launcher's view of it, in one ``bytearray``.

    Layout (little-endian, every array 8-byte aligned; ``w = 3n + 2``, ``m = 2n``)::

        header        HEADER: magic, size, version, n, n_vr, max_keys, offsets, interrupted
        state block   STATE_HEAD: commits, mode, flags, current, time, tolerance;
                      z[2][w] (the two buffers z = [y, v, u, d, 1]); parameters
                      [m_c, k, g, c, y1_start.., v1_start..]
        alias table   KEYS_HEAD: n_keys; keys[MAX_KEYS], the raw step sizes phi is for
        phi           [m x w] doubles, row-major: one exact step is x+ = phi z
        vr table      n_vr VR_ENTRY: (valueReference, position in z | INPUT_BIT)

    The state block is replaced only by :meth:`commit`, one slice assignment, which also
    counts the commits (the launcher's guard tells from the count whether an interrupted
    call had its effect). ``phi`` and the alias table are a cache the model fills and the
    launcher reads; ``interrupted`` is written by the launcher's guard.
    """

    def __init__(self, n, vr_entries):
        w, m = WIDTH(n), ROWS(n)
        self.n, self.width, self.rows = n, w, m
        self.n_par = len(PARAMETERS) + 2 * n
        self.off_state = HEADER.size
        self.off_keys = self.off_state + STATE_HEAD.size + 8 * (2 * w + self.n_par)
        self.off_phi = self.off_keys + KEYS_HEAD.size + 8 * MAX_KEYS
        self.off_vr = self.off_phi + 8 * m * w
        # then two cache lines of nothing: the next object malloc places (another instance's descriptor,
        # stepped from another thread) shares no line with this one's value-reference table (false sharing)
        size = self.off_vr + VR_ENTRY.size * len(vr_entries) + GUARD
        self.buf = bytearray(size)
        HEADER.pack_into(self.buf, 0, MAGIC, size, VERSION, n, len(vr_entries), MAX_KEYS, self.off_state,
                         self.off_keys, self.off_phi, self.off_vr, 0, 0)
        for i, (vr, where) in enumerate(vr_entries):
            VR_ENTRY.pack_into(self.buf, self.off_vr + i * VR_ENTRY.size, vr, where)
        self._view = memoryview(self.buf)
        self._state = self._view[self.off_state:self.off_keys]
        self.live = self._state.cast("d")  # read-only use: the committed state, as doubles
        self._phi = self._view[self.off_phi:self.off_vr].cast("d")
        self._keys = self._view[self.off_keys:self.off_phi]

    def head(self):
        """``(commits, mode, flags, current, time, tolerance)`` as committed."""
        return STATE_HEAD.unpack_from(self._state)

    def stage(self):
        return Staged(bytearray(self._state), self.width)

    def commit(self, s):
        """Make ``s`` the state, in one step (the last thing an entry point does)."""
        STATE_HEAD.pack_into(s.raw, 0, (s.commits + 1) & 0xFFFFFFFF, s.mode, s.flags, s.current, s.time,
                             s.tolerance)
        self._state[:] = s.raw

    def forget_phi(self):
        """No step size is valid for ``phi`` any more: the fast path asks the model again."""
        KEYS_HEAD.pack_into(self._keys, 0, 0, 0)

    def show_phi(self, phi, keys):
        """Let the fast path step with ``phi`` for the raw step sizes ``keys`` (at most MAX_KEYS)."""
        self.forget_phi()
        self._phi[:] = _doubles(phi)
        self.alias(keys)

    def alias(self, keys):
        """``phi`` is valid for the raw step sizes ``keys``: one write, so the table is never half-set."""
        keys = list(keys)[-MAX_KEYS:]
        self._keys[:] = struct.pack(f"<2I{MAX_KEYS}d", len(keys), 0, *(keys + [0.0] * (MAX_KEYS - len(keys))))
