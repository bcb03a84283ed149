"""Episode replay buffer with compact storage and sampling of sequence chunks for the GRU.

An episode of T transitions is stored as T+1 *steps*: step t holds ``obs_t``, ``state_t``
and ``mask_t`` (the state mask, for target maxima) and, for t < T, ``action_t``,
``reward_t`` (per agent), ``global_reward_t`` and ``terminated_t``. Keeping the step after
the last transition is what lets the learner bootstrap across a time limit.

Storage, per field and per block of ``block`` steps:

* floats go through a *palette*: while a field has at most 256 distinct values (our
  observations have ~40: 0/1 and distances k/(rows+cols-2)), each value is stored as a
  uint8 code, exactly. A field that outgrows its palette falls back to float16 with
  ``float_bits`` mantissa bits kept (the visit-count state; relative error < 2^-bits),
  except rewards, which the TD targets need exactly, and blocks beyond float16's range:
  those are stored as float32;
* masks and flags are bit-packed, actions uint8;
* each block is zlib-compressed (``compression`` level; 0 stores it raw).

Sampling returns aligned chunks: chunk k of an episode covers transitions
``[k*L, (k+1)*L)`` with ``burn_in`` earlier steps in front (to rebuild the GRU state) and
every (episode, chunk) pair equally likely: every transition is equally likely when episode
lengths are multiples of ``L`` (the warehouse's 500 steps and ``L`` = 50), and those of a
short last chunk a little more likely otherwise.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from typing import Any

import numpy as np

PALETTE_SIZE = 256
_FLOAT_FIELDS = ("obs", "state", "reward", "global_reward")
_EXACT_FIELDS = ("reward", "global_reward")  # never rounded: they enter the TD targets
_FLOAT16_MAX = 65504.0
_FIELDS = ("obs", "state", "mask", "action", "reward", "global_reward", "terminated")


@dataclass
class Episodes:
    """B complete episodes as arrays over steps (``T1 = T_max + 1``), shorter ones padded.

    Attributes:
        obs: ``(B, T1, N, *obs_shape)`` float32.
        state: ``(B, T1, *state_shape)`` float32.
        mask: ``(B, T1, N, A)`` bool, state masks.
        action: ``(B, T1, N)`` int (row t < length valid).
        reward: ``(B, T1, N)`` float32 individual rewards.
        global_reward: ``(B, T1)`` float32 team reward.
        terminated: ``(B, T1)`` bool, transition t ended the episode by termination.
        length: ``(B,)`` int, transitions T of each episode.
    """

    obs: np.ndarray
    state: np.ndarray
    mask: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    global_reward: np.ndarray
    terminated: np.ndarray
    length: np.ndarray


@dataclass
class Chunks:
    """A training batch of S sequences; W = burn_in + L + 1 steps, the train part starts
    at index ``burn_in``.

    Attributes:
        obs: ``(S, W, N, *obs_shape)`` float32 (zeros before an episode's start).
        reset: ``(S, W)`` bool, an episode starts at this step: zero the GRU state first.
        state: ``(S, L+1, *state_shape)`` float32 for steps ``s .. s+L``.
        mask: ``(S, L+1, N, A)`` bool for steps ``s .. s+L`` (index 1.. are next states).
        action, reward: ``(S, L, N)``; global_reward, terminated, valid: ``(S, L)``.
    """

    obs: np.ndarray
    reset: np.ndarray
    state: np.ndarray
    mask: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    global_reward: np.ndarray
    terminated: np.ndarray
    valid: np.ndarray
    burn_in: int


def _time_axis(ndim: int) -> int:
    """Where palette codes keep the time axis: behind all but the last two (spatial) axes."""
    return max(0, ndim - 3)


class _FloatCodec:
    """Palette of up to 256 exact values; once outgrown, float16 (``bits`` mantissa bits),
    or float32 when ``exact`` (or when a block exceeds float16's range)."""

    def __init__(self, bits: int, exact: bool = False) -> None:
        self.exact = exact
        self.values = np.zeros(0, dtype=np.float32)  # sorted
        self._by_code = np.zeros(0, dtype=np.float32)  # value of each code
        self._order = np.zeros(0, dtype=np.int64)  # code of each sorted position
        self.bits = bits
        self.overflow = False

    def encode(self, x: np.ndarray) -> tuple[int, bytes]:
        """A block ``(steps, *rest)`` -> ``(kind, payload)``.

        Kind 1, palette codes, stored with the time axis moved behind the leading
        non-spatial axes (obs: ``(N, C, steps, H, W)``) so that each agent's channel over
        time is contiguous, which zlib compresses ~15% better. Kind 2, float16 with
        ``bits`` mantissa bits, XOR-ed with the previous step and byte-shuffled (high bytes
        first): slowly changing values become runs of zero bytes.
        """
        x = np.asarray(x, dtype=np.float32)
        flat = np.ascontiguousarray(x).ravel()
        if not self.overflow:
            codes = self._codes(flat)
            if codes is not None:
                moved = np.moveaxis(codes.reshape(x.shape), 0, _time_axis(x.ndim))
                return 1, np.ascontiguousarray(moved).tobytes()
            self.overflow = True
        finite = flat[np.isfinite(flat)]
        if self.exact or (finite.size and np.abs(finite).max() > _FLOAT16_MAX):
            return 3, flat.tobytes()  # kind 3: float32 as it is
        h = flat.astype(np.float16).view(np.uint16).reshape(x.shape[0], -1)
        drop = 10 - self.bits
        if drop:
            h = ((h >> drop) << drop).astype(np.uint16)
        d = h.copy()
        d[1:] ^= h[:-1]
        return 2, ((d >> 8).astype(np.uint8).tobytes() + (d & 0xFF).astype(np.uint8).tobytes())

    def decode_rows(
        self, kind: int, raw: bytes, shape: tuple[int, ...], a: int, b: int
    ) -> np.ndarray:
        """Steps ``a .. b-1`` of a block of ``shape = (steps, *rest)`` as float32."""
        if kind == 1:
            t = _time_axis(len(shape))
            moved = list(shape)
            moved.insert(t, moved.pop(0))
            codes = np.frombuffer(raw, dtype=np.uint8).reshape(moved)
            rows = np.take(self._by_code, codes[(slice(None),) * t + (slice(a, b),)])
            return np.moveaxis(rows, t, 0)
        if kind == 3:
            return np.frombuffer(raw, dtype=np.float32).reshape(shape)[a:b].copy()
        n = int(np.prod(shape))
        u8 = np.frombuffer(raw, dtype=np.uint8)
        d = ((u8[:n].astype(np.uint16) << 8) | u8[n:]).reshape(shape[0], -1)
        h = np.bitwise_xor.accumulate(d[:b], axis=0)[a:b]
        return h.view(np.float16).astype(np.float32).reshape(b - a, *shape[1:])

    def _codes(self, flat: np.ndarray) -> np.ndarray | None:
        pal = self.values
        if pal.size:
            idx = np.minimum(np.searchsorted(pal, flat), pal.size - 1)
            miss = pal[idx] != flat
        else:
            miss = np.ones(flat.shape, dtype=bool)
        if miss.any():
            new = np.unique(flat[miss])
            if np.isnan(new).any() or pal.size + new.size > PALETTE_SIZE:
                return None
            # Codes of stored blocks must stay valid, so values are only ever appended;
            # ``_order`` maps sorted positions back to codes.
            self._append(new)
            pal = self.values
            idx = np.searchsorted(pal, flat)
        return self._order[idx].astype(np.uint8)

    def _append(self, new: np.ndarray) -> None:
        self._by_code = np.concatenate([self._by_code, new.astype(np.float32)])
        order = np.argsort(self._by_code, kind="stable")
        self.values = self._by_code[order]
        self._order = order

    def state_dict(self) -> dict[str, Any]:
        return {"by_code": self._by_code.copy(), "bits": self.bits, "overflow": self.overflow}

    def load_state_dict(self, d: dict[str, Any]) -> None:
        self.bits, self.overflow = int(d["bits"]), bool(d["overflow"])
        self._by_code = np.zeros(0, dtype=np.float32)
        self.values = np.zeros(0, dtype=np.float32)
        self._order = np.zeros(0, dtype=np.int64)
        if len(d["by_code"]):
            self._append(np.asarray(d["by_code"], dtype=np.float32))


class EpisodeBuffer:
    """FIFO buffer of up to ``capacity`` episodes.

    Args:
        capacity: episodes kept; the oldest is dropped first.
        n_agents, n_actions, obs_shape, state_shape: sizes of the environment.
        block: steps per stored block.
        compression: zlib level (0: no zlib).
        float_bits: float16 mantissa bits kept for fields that outgrow their palette.
    """

    def __init__(
        self,
        capacity: int,
        n_agents: int,
        n_actions: int,
        obs_shape: tuple[int, ...],
        state_shape: tuple[int, ...],
        block: int = 50,
        compression: int = 3,
        float_bits: int = 7,
    ) -> None:
        self.capacity = capacity
        self.n_agents, self.n_actions = n_agents, n_actions
        self.obs_shape, self.state_shape = tuple(obs_shape), tuple(state_shape)
        self.block, self.compression = block, compression
        self.codecs = {f: _FloatCodec(float_bits, f in _EXACT_FIELDS) for f in _FLOAT_FIELDS}
        self.episodes: list[dict[str, Any]] = []  # ring storage
        self.start = 0  # index of the oldest episode in ``episodes`` once full
        self.added = 0  # episodes ever added
        self._nbytes = 0

    def __len__(self) -> int:
        return len(self.episodes)

    @property
    def nbytes(self) -> int:
        """Bytes of stored payload (blocks), the memory that grows with the buffer."""
        return self._nbytes

    # ------------------------------------------------------------------ writing
    def _shape(self, field: str, steps: int) -> tuple[int, ...]:
        N, A = self.n_agents, self.n_actions
        return {
            "obs": (steps, N, *self.obs_shape),
            "state": (steps, *self.state_shape),
            "mask": (steps, N, A),
            "action": (steps, N),
            "reward": (steps, N),
            "global_reward": (steps,),
            "terminated": (steps,),
        }[field]

    def _pack(self, raw: bytes) -> bytes:
        return zlib.compress(raw, self.compression) if self.compression else raw

    def _unpack(self, data: bytes) -> bytes:
        return zlib.decompress(data) if self.compression else data

    def add(self, episodes: Episodes) -> None:
        """Store every episode of the batch (one per row)."""
        for b in range(episodes.length.shape[0]):
            T = int(episodes.length[b])
            steps = T + 1
            blocks = []
            for lo in range(0, steps, self.block):
                hi = min(lo + self.block, steps)
                blk: dict[str, tuple[int, bytes]] = {}
                for name in _FLOAT_FIELDS:
                    arr = getattr(episodes, name)[b, lo:hi]
                    kind, raw = self.codecs[name].encode(arr)
                    blk[name] = (kind, self._pack(raw))
                mask = np.packbits(episodes.mask[b, lo:hi].reshape(hi - lo, -1), axis=1)
                blk["mask"] = (0, self._pack(mask.tobytes()))
                act = episodes.action[b, lo:hi].astype(
                    np.uint8 if self.n_actions <= 256 else np.int32
                )
                blk["action"] = (0, self._pack(act.tobytes()))
                term = np.packbits(episodes.terminated[b, lo:hi].astype(bool))
                blk["terminated"] = (0, self._pack(term.tobytes()))
                blocks.append(blk)
            record: dict[str, Any] = {
                "length": T,
                "blocks": blocks,
                "nbytes": sum(len(p) for blk in blocks for _, p in blk.values()),
            }
            self._nbytes += record["nbytes"]
            if len(self.episodes) < self.capacity:
                self.episodes.append(record)
            else:
                self._nbytes -= self.episodes[self.start]["nbytes"]
                self.episodes[self.start] = record
                self.start = (self.start + 1) % self.capacity
            self.added += 1

    # ------------------------------------------------------------------ reading
    def _read(
        self,
        record: dict[str, Any],
        name: str,
        lo: int,
        hi: int,
        out: np.ndarray,
        cache: dict[tuple[int, int, str], bytes],
    ) -> None:
        """Decode steps ``lo .. hi-1`` of field ``name`` of an episode into ``out``.

        Only the blocks that overlap the range are decompressed (once per ``cache``), and
        only the requested steps are decoded, straight into the output array.
        """
        B = self.block
        T1 = record["length"] + 1
        per = int(np.prod(self._shape(name, 1)))
        flat = out.reshape(hi - lo, per)
        for k in range(lo // B, (hi - 1) // B + 1):
            key = (id(record), k, name)
            raw = cache.get(key)
            kind, data = record["blocks"][k][name]
            if raw is None:
                raw = cache[key] = self._unpack(data)
            b0 = k * B
            a, b = max(lo, b0) - b0, min(hi, b0 + B) - b0  # rows of this block
            dst = flat[b0 + a - lo : b0 + b - lo]
            steps = min(B, T1 - b0)
            if name in _FLOAT_FIELDS:
                rows = self.codecs[name].decode_rows(kind, raw, self._shape(name, steps), a, b)
                dst[:] = rows.reshape(b - a, per)
            elif name == "mask":
                bits = np.frombuffer(raw, dtype=np.uint8).reshape(steps, -1)[a:b]
                dst[:] = np.unpackbits(bits, axis=1, count=per).astype(bool)
            elif name == "action":
                dtype = np.uint8 if self.n_actions <= 256 else np.int32
                dst[:] = np.frombuffer(raw, dtype=dtype).reshape(steps, per)[a:b]
            else:  # terminated
                bits = np.unpackbits(np.frombuffer(raw, dtype=np.uint8), count=steps)
                dst[:] = bits[a:b].astype(bool).reshape(b - a, 1)

    def episode(self, i: int) -> dict[str, np.ndarray]:
        """Episode ``i`` (0 = oldest stored) decoded: every field over its T+1 steps."""
        record = self.episodes[(self.start + i) % len(self.episodes)]
        T1 = record["length"] + 1
        dtypes = {"mask": bool, "action": np.int64, "terminated": bool}
        out: dict[str, np.ndarray] = {}
        cache: dict[tuple[int, int, str], bytes] = {}
        for name in _FIELDS:
            out[name] = np.empty(self._shape(name, T1), dtype=dtypes.get(name, np.float32))
            self._read(record, name, 0, T1, out[name], cache)
        out["length"] = np.asarray(record["length"], dtype=np.int64)
        return out

    def sample(
        self, batch_size: int, chunk_len: int, burn_in: int, rng: np.random.Generator
    ) -> Chunks:
        """``batch_size`` aligned chunks of ``chunk_len`` transitions (see module doc)."""
        if not self.episodes:
            raise RuntimeError("sample() from an empty buffer")
        L, S = chunk_len, batch_size
        lengths = np.array([r["length"] for r in self.episodes])
        n_chunks = -(-lengths // L)
        cum = np.cumsum(n_chunks)
        picks = rng.integers(0, cum[-1], size=S)
        ep = np.searchsorted(cum, picks, side="right")
        chunk = picks - (cum[ep] - n_chunks[ep])
        W = burn_in + L + 1
        N, A = self.n_agents, self.n_actions
        out = Chunks(
            obs=np.zeros((S, W, N, *self.obs_shape), dtype=np.float32),
            reset=np.zeros((S, W), dtype=bool),
            state=np.zeros((S, L + 1, *self.state_shape), dtype=np.float32),
            mask=np.ones((S, L + 1, N, A), dtype=bool),
            action=np.zeros((S, L, N), dtype=np.int64),
            reward=np.zeros((S, L, N), dtype=np.float32),
            global_reward=np.zeros((S, L), dtype=np.float32),
            terminated=np.zeros((S, L), dtype=bool),
            valid=np.zeros((S, L), dtype=bool),
            burn_in=burn_in,
        )
        cache: dict[tuple[int, int, str], bytes] = {}
        for i in range(S):
            record = self.episodes[int(ep[i])]
            T = record["length"]
            s = int(chunk[i]) * L
            lo, hi = max(0, s - burn_in), min(s + L + 1, T + 1)
            w0 = lo - (s - burn_in)  # window index of step lo
            self._read(record, "obs", lo, hi, out.obs[i, w0 : w0 + hi - lo], cache)
            if lo == 0:
                out.reset[i, w0] = True
            n = hi - s  # steps from s on: the train part and the next state
            self._read(record, "state", s, hi, out.state[i, :n], cache)
            self._read(record, "mask", s, hi, out.mask[i, :n], cache)
            m = min(L, T - s)  # real transitions in this chunk
            for name in ("action", "reward", "global_reward", "terminated"):
                self._read(record, name, s, s + m, getattr(out, name)[i, :m], cache)
            out.valid[i, :m] = True
        return out

    # ------------------------------------------------------------------ persistence
    def state_dict(self) -> dict[str, Any]:
        """The buffer as arrays and plain data (what a checkpoint holds): the episodes'
        ``lengths`` ``(E,)``, each block's field ``kinds`` and payload ``sizes`` ``(blocks,
        fields)`` in ring order, and their ``payload``, concatenated ``(bytes,)`` uint8."""
        blocks = [blk for record in self.episodes for blk in record["blocks"]]
        return {
            "block": self.block,
            "lengths": np.array([r["length"] for r in self.episodes], dtype=np.int64),
            "kinds": np.array(
                [[blk[f][0] for f in _FIELDS] for blk in blocks], dtype=np.int8
            ).reshape(-1, len(_FIELDS)),
            "sizes": np.array(
                [[len(blk[f][1]) for f in _FIELDS] for blk in blocks], dtype=np.int64
            ).reshape(-1, len(_FIELDS)),
            "payload": np.frombuffer(
                bytearray().join(blk[f][1] for blk in blocks for f in _FIELDS), dtype=np.uint8
            ),
            "start": self.start,
            "added": self.added,
            "nbytes": self._nbytes,
            "codecs": {k: c.state_dict() for k, c in self.codecs.items()},
        }

    def load_state_dict(self, d: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`; ValueError if it does not describe this buffer's
        blocks (another ``block``, sizes that do not add up)."""
        if int(d["block"]) != self.block:
            raise ValueError(f"the saved buffer has blocks of {d['block']} steps, not {self.block}")
        lengths = np.asarray(d["lengths"], dtype=np.int64)
        kinds, sizes = np.asarray(d["kinds"]), np.asarray(d["sizes"])
        payload = np.ascontiguousarray(d["payload"], dtype=np.uint8)
        per_episode = -(-(lengths + 1) // self.block)
        F = len(_FIELDS)
        if (
            lengths.ndim != 1
            or len(lengths) > self.capacity
            or (lengths < 0).any()
            or kinds.shape != (int(per_episode.sum()), F)
            or sizes.shape != kinds.shape
            or (sizes < 0).any()
            or payload.ndim != 1
            or int(sizes.sum()) != payload.size
        ):
            raise ValueError("the saved replay buffer's arrays do not fit together")
        offset, row = 0, 0
        episodes = []
        for T, n_blocks in zip(lengths.tolist(), per_episode.tolist(), strict=True):
            blocks = []
            for _ in range(n_blocks):
                blk = {}
                for f, kind, size in zip(
                    _FIELDS, kinds[row].tolist(), sizes[row].tolist(), strict=True
                ):
                    blk[f] = (kind, payload[offset : offset + size].tobytes())
                    offset += size
                blocks.append(blk)
                row += 1
            nbytes = sum(len(p) for blk in blocks for _, p in blk.values())
            episodes.append({"length": T, "blocks": blocks, "nbytes": nbytes})
        self.episodes = episodes
        self.start, self.added, self._nbytes = int(d["start"]), int(d["added"]), int(d["nbytes"])
        for k, c in self.codecs.items():
            c.load_state_dict(d["codecs"][k])

    # ------------------------------------------------------------------ sizes
    # zlib's ratio on the warehouse's stored blocks is ~9 (small layout); a safe lower bound.
    ASSUMED_ZLIB_RATIO = 4

    @classmethod
    def estimate_bytes(
        cls,
        capacity: int,
        n_agents: int,
        n_actions: int,
        obs_shape: tuple[int, ...],
        state_shape: tuple[int, ...],
        steps: int,
        compression: int,
    ) -> int:
        """About the bytes of a full buffer of ``capacity`` episodes of ``steps`` steps,
        before any is stored: palette codes (1 byte) for observations and rewards, float16
        for the state, bits for masks, divided by :data:`ASSUMED_ZLIB_RATIO` when blocks are
        compressed. For refusing sizes that cannot fit, not a bound: ``nbytes`` is the truth."""
        N, A = n_agents, n_actions
        per_step = (
            N * int(np.prod(obs_shape))
            + 2 * int(np.prod(state_shape))
            + (N * A + 7) // 8
            + N * (1 if A <= 256 else 4)  # actions
            + N
            + 1  # rewards
            + 1  # terminated (a bit), rounded up
        )
        raw = capacity * steps * per_step
        return raw // cls.ASSUMED_ZLIB_RATIO if compression else raw


def episode_step_bytes(
    n_agents: int, n_actions: int, obs_shape: tuple[int, ...], state_shape: tuple[int, ...]
) -> int:
    """Bytes of one step of one environment in :class:`Episodes` (float32 observations and
    state, bool masks, int64 actions, float32 rewards)."""
    N = n_agents
    obs, state = int(np.prod(obs_shape)), int(np.prod(state_shape))
    return 4 * N * obs + 4 * state + N * n_actions + 8 * N + 4 * N + 4 + 1


def chunk_bytes(
    batch_size: int,
    chunk_len: int,
    burn_in: int,
    n_agents: int,
    n_actions: int,
    obs_shape: tuple[int, ...],
    state_shape: tuple[int, ...],
) -> int:
    """Bytes of the :class:`Chunks` that :meth:`EpisodeBuffer.sample` returns."""
    S, L, N = batch_size, chunk_len, n_agents
    W = burn_in + L + 1
    obs, state = int(np.prod(obs_shape)), int(np.prod(state_shape))
    return S * (
        W * (4 * N * obs + 1)
        + (L + 1) * (4 * state + N * n_actions)
        + L * (8 * N + 4 * N + 4 + 1 + 1)
    )
