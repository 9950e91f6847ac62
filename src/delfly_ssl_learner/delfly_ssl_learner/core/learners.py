"""The four learners of the paper behind one interface (paper §III-B).

- `widrow_hoff`: ADALINE a = W·p + b trained with the Widrow-Hoff rule (α = 0.05).
- `knn`: k-NN regression over every labelled histogram.
- `knn_fifo`: k-NN over the most recent `capacity` histograms.
- `knn_clustered`: k-NN over at most `capacity` points; to make room, pairs are merged into
  one point. The paper's rule (`merge='plain'`, `label_weight=0`) merges the most similar
  pair into the plain average of their histograms and labels; the default (Ward's rule) merges
  the pair whose merge adds the least squared error -- weighted by how many samples each
  point stands for, with a small term for the distance between their labels -- into the
  weighted average. The store keeps every point's nearest neighbour, so an insertion costs
  O(M·R) plus the points whose neighbour was merged, instead of the firmware's O(M²·R) pair
  search.

Every learner returns an estimate with a spread: the standard deviation of the k
neighbours' labels for k-NN, and the running RMS training error for Widrow-Hoff.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any, ClassVar, NamedTuple

import numpy as np

from .errors import ConfigurationError, LearnerError

DEFAULT_K = 5
DEFAULT_CAPACITY = 500
DEFAULT_LEARNING_RATE = 0.05
# How a pair is chosen and merged: 'plain' (the paper's: the closest pair, its plain mean),
# 'weighted' (the closest pair, the mean weighted by the samples each point stands for),
# 'ward' (the pair whose merge adds the least squared error, weighted mean).
MERGE_RULES = ('plain', 'weighted', 'ward')
# Which pairs a batch merges: 'disjoint' (the firmware's: one closest pair per new sample,
# no point twice) or 'sequential' (the closest pair, again and again, merged points too).
PAIRINGS = ('disjoint', 'sequential')
# Chosen over the simulated rooms kept for tuning, confirmed on the reporting rooms
# (docs/results.md): Ward's rule with a small label term keeps the clustered memory close to
# k-NN over all points, where the paper's plain rule lost much more (one cluster ended up
# standing for a large share of all samples).
DEFAULT_MERGE = 'ward'
DEFAULT_LABEL_WEIGHT = 0.1  # per metre, against histogram frequencies
DEFAULT_PAIRING = 'disjoint'
LEARNER_KINDS = ('knn_clustered', 'knn', 'knn_fifo', 'widrow_hoff')
# Bounds, so a forged model file cannot make us allocate gigabytes (and a node refuses what
# no model file could hold).
MAX_K = 1_000
MAX_CAPACITY = 200_000
MAX_LABEL_WEIGHT = 1e6
_FLOAT64 = np.dtype(np.float64)  # a singleton: `is` is the cheap dtype test
_GROUPED_ROWS = 16  # distance rows from which Ward's factors are made per distinct weight


@dataclass(frozen=True)
class LearnerParameter:
    """One parameter of a learner kind: its default (whose type is the parameter's), why it
    exists, and the values it takes (a range for numbers, the choices for text). The learner
    node's parameter table, the model file's checks and the learners themselves read it."""

    name: str
    default: int | float | str
    description: str
    minimum: float | None = None
    maximum: float | None = None
    minimum_excluded: bool = False
    choices: tuple[str, ...] = ()
    # Settable while the learner runs (`Learner.retune`): the stored points stay valid
    # under the new value. `capacity` is not: a smaller store would have to merge at once.
    run_time: bool = True

    def problem(self, value: Any) -> str | None:
        """Why `value` cannot be this parameter (None: it can)."""
        if isinstance(self.default, str):
            if value in self.choices:
                return None
            return f'must be one of {", ".join(self.choices)}, got {value!r}'
        integer = isinstance(self.default, int)
        if isinstance(value, bool) or not isinstance(value, int if integer else (int, float)):
            return f'must be {"an integer" if integer else "a number"}, got {value!r}'
        if not math.isfinite(value):
            return f'must be finite, got {value}'
        low, high = self.minimum, self.maximum
        if (low is not None and (value <= low if self.minimum_excluded else value < low)) or (
            high is not None and value > high
        ):
            return f'must lie within {self.range}, got {value}'
        return None

    @property
    def range(self) -> str:
        """The values it takes, in words: `1..1000`, `(0, 1]`, `[0, 1e+06]`, `a, b`."""
        if self.choices:
            return ', '.join(self.choices)
        if isinstance(self.default, int):
            return f'{self.minimum:g}..{self.maximum:g}'
        return f'{"(" if self.minimum_excluded else "["}{self.minimum:g}, {self.maximum:g}]'

    def checked(self, value: Any) -> Any:
        """The value as the learner keeps it (a float for a number parameter), or
        ConfigurationError naming the parameter."""
        problem = self.problem(value)
        if problem:
            raise ConfigurationError(f'{self.name} {problem}')
        return float(value) if isinstance(self.default, float) else value


K = LearnerParameter(
    'k', DEFAULT_K, 'neighbours averaged by the k-NN learners', minimum=1, maximum=MAX_K
)
CAPACITY = LearnerParameter(
    'capacity',
    DEFAULT_CAPACITY,
    'stored points of knn_clustered and knn_fifo',
    minimum=1,
    maximum=MAX_CAPACITY,
    run_time=False,
)
CLUSTERED_CAPACITY = replace(CAPACITY, minimum=2)  # a merge needs a pair
MERGE = LearnerParameter(
    'merge',
    DEFAULT_MERGE,
    'knn_clustered, how pairs are chosen and merged: ward (least added squared error, means '
    'weighted by samples), weighted, plain (the paper: closest pair, plain mean)',
    choices=MERGE_RULES,
)
LABEL_WEIGHT = LearnerParameter(
    'label_weight',
    DEFAULT_LABEL_WEIGHT,
    'knn_clustered: weight per metre of the label difference of two points in the merge '
    'cost (0: histograms only, as the paper)',
    minimum=0.0,
    maximum=MAX_LABEL_WEIGHT,
)
PAIRING = LearnerParameter(
    'pairing',
    DEFAULT_PAIRING,
    'knn_clustered: disjoint (one closest pair per new sample, as the firmware) or '
    'sequential (the closest pair again and again)',
    choices=PAIRINGS,
)
LEARNING_RATE = LearnerParameter(
    'learning_rate',
    DEFAULT_LEARNING_RATE,
    'Widrow-Hoff learning rate alpha',
    minimum=0.0,
    maximum=1.0,
    minimum_excluded=True,
)
# The one table: which parameters each learner kind takes, and their ranges.
LEARNER_PARAMETERS: dict[str, tuple[LearnerParameter, ...]] = {
    'knn_clustered': (K, CLUSTERED_CAPACITY, MERGE, LABEL_WEIGHT, PAIRING),
    'knn': (K,),
    'knn_fifo': (K, CAPACITY),
    'widrow_hoff': (LEARNING_RATE,),
}
# Every parameter name once, as a node declares it (a shared name with its widest range;
# the kind's own range is checked with the kind, `learner_parameters`).
ALL_LEARNER_PARAMETERS = (K, CAPACITY, MERGE, LABEL_WEIGHT, PAIRING, LEARNING_RATE)


def _kind_table(kind: str) -> dict[str, LearnerParameter]:
    table = LEARNER_PARAMETERS.get(kind)
    if table is None:
        raise ConfigurationError(f'unknown learner {kind!r} (one of {LEARNER_KINDS})')
    return {parameter.name: parameter for parameter in table}


def checked_parameters(kind: str, parameters: Mapping[str, Any]) -> dict[str, Any]:
    """A learner kind's parameters, each checked (ConfigurationError for a name the kind does
    not take or a value outside its range); missing ones are left to their defaults."""
    table = _kind_table(kind)
    unknown = set(parameters) - set(table)
    if unknown:
        raise ConfigurationError(
            f'parameters for {kind} must be a subset of {sorted(table)}, got {sorted(unknown)}'
        )
    return {name: table[name].checked(value) for name, value in parameters.items()}


def learner_parameters(kind: str, values: Mapping[str, Any]) -> dict[str, Any]:
    """The parameters `kind` takes, from `values` that may hold every kind's (a node's
    parameters), checked with the kind's ranges; missing ones get their defaults."""
    table = _kind_table(kind)
    return checked_parameters(
        kind, {name: values.get(name, parameter.default) for name, parameter in table.items()}
    )


def run_time_changes(
    kind: str, before: Mapping[str, Any], after: Mapping[str, Any]
) -> dict[str, Any]:
    """The parameters of `kind` that differ between two configurations and may change while
    the learner runs (ConfigurationError for one that may not)."""
    changed = {}
    for parameter in LEARNER_PARAMETERS[kind]:
        name = parameter.name
        if name in after and after[name] != before.get(name, parameter.default):
            if not parameter.run_time:
                raise ConfigurationError(f'{name} of {kind} cannot change while it runs')
            changed[name] = parameter.checked(after[name])
    return changed


def with_defaults(kind: str, parameters: Mapping[str, Any]) -> dict[str, Any]:
    """Every parameter of `kind`: the given ones, and the defaults of the others."""
    return {**{p.name: p.default for p in LEARNER_PARAMETERS[kind]}, **parameters}


class Estimate(NamedTuple):
    """A distance estimate in metres and its spread (NaN when unknown). A named tuple: made
    once per region and frame, it costs less than a frozen dataclass."""

    distance: float
    spread: float


NO_ESTIMATE = Estimate(math.nan, math.nan)


class Learner(ABC):
    """Learns from labelled histograms, estimates distance from one histogram."""

    kind: ClassVar[str]

    def __init__(self, num_bins: int) -> None:
        if num_bins < 1:
            raise ConfigurationError(f'num_bins must be >= 1, got {num_bins}')
        self.num_bins = int(num_bins)

    # --- interface -----------------------------------------------------------------------
    @abstractmethod
    def _learn_validated(self, histograms: np.ndarray, labels: np.ndarray) -> None: ...

    @abstractmethod
    def estimate(self, histogram: np.ndarray) -> Estimate:
        """Distance estimate for one histogram of num_bins frequencies."""

    @property
    @abstractmethod
    def training_samples(self) -> int:
        """Points stored (k-NN) or samples trained on (Widrow-Hoff)."""

    @property
    def capacity(self) -> int:
        """Maximum number of stored points; 0 means unbounded."""
        return 0

    @abstractmethod
    def reset(self) -> None:
        """Forget everything learned."""

    @abstractmethod
    def parameters(self) -> dict[str, Any]:
        """Parameters that, with the state, fully describe the learner (for model files)."""

    @abstractmethod
    def state(self) -> dict[str, np.ndarray]:
        """Learned state as plain arrays (for model files)."""

    def retune(self, **parameters: Any) -> None:
        """Change run-time parameters (`LearnerParameter.run_time`, checked by the caller
        with `run_time_changes`) of a learner that keeps what it learned."""
        for name, value in parameters.items():
            self._retune(name, value)

    def _retune(self, name: str, value: Any) -> None:
        raise ConfigurationError(f'{self.kind} has no run-time parameter {name!r}')

    @abstractmethod
    def _load_validated_state(self, state: dict[str, np.ndarray]) -> None: ...

    # --- shared validation -----------------------------------------------------------------
    def learn(self, histograms: np.ndarray, labels: np.ndarray) -> int:
        """Learn from (M, R) histograms with (M,) labels in metres; returns M."""
        rows = np.asarray(histograms, dtype=np.float64)
        targets = np.asarray(labels, dtype=np.float64).reshape(-1)
        if rows.ndim == 1 and rows.size == self.num_bins:
            rows = rows[None, :]
        if rows.size == 0 and targets.size == 0:
            return 0
        if rows.ndim != 2 or rows.shape[1] != self.num_bins:
            raise LearnerError(f'histograms must be (M, {self.num_bins}), got {rows.shape}')
        if rows.shape[0] != targets.size:
            raise LearnerError(f'{rows.shape[0]} histograms but {targets.size} labels')
        if not (np.all(np.isfinite(rows)) and np.all(np.isfinite(targets))):
            raise LearnerError('histograms and labels must be finite')
        self._learn_validated(rows, targets)
        return int(targets.size)

    def estimate_many(self, histograms: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distances and spreads for (M, R) histograms (offline evaluation)."""
        rows = self._check_rows(histograms)
        results = [self.estimate(row) for row in rows]
        return (
            np.array([r.distance for r in results], dtype=np.float64),
            np.array([r.spread for r in results], dtype=np.float64),
        )

    def load_state(self, state: dict[str, np.ndarray]) -> None:
        """Replace the learned state; raises LearnerError (state unchanged) if invalid."""
        for name, value in state.items():
            if not np.all(np.isfinite(value)):
                raise LearnerError(f'state array {name!r} contains non-finite values')
        self._load_validated_state(state)

    def _check_row(self, histogram: np.ndarray) -> np.ndarray:
        row = np.asarray(histogram, dtype=np.float64).reshape(-1)
        if row.size != self.num_bins:
            raise LearnerError(f'histogram has {row.size} bins, expected {self.num_bins}')
        return row

    def _check_rows(self, histograms: np.ndarray) -> np.ndarray:
        rows = np.asarray(histograms, dtype=np.float64)
        if rows.ndim != 2 or rows.shape[1] != self.num_bins:
            raise LearnerError(f'histograms must be (M, {self.num_bins}), got {rows.shape}')
        return rows


class WidrowHoffLearner(Learner):
    """ADALINE: a = W·p + b, updated per labelled sample with W += 2αe·p, b += 2αe."""

    kind = 'widrow_hoff'
    # Weight of the newest squared error in the running RMS used as spread.
    ERROR_AVERAGING = 0.05

    def __init__(self, num_bins: int, learning_rate: float = DEFAULT_LEARNING_RATE) -> None:
        super().__init__(num_bins)
        self.learning_rate = float(LEARNING_RATE.checked(learning_rate))
        self.reset()

    def reset(self) -> None:
        self.weights = np.zeros(self.num_bins)
        self.bias = 0.0
        self.mean_squared_error = math.nan
        self._trained = 0

    def _learn_validated(self, histograms: np.ndarray, labels: np.ndarray) -> None:
        step = 2.0 * self.learning_rate
        for row, label in zip(histograms, labels, strict=True):
            error = label - (float(self.weights @ row) + self.bias)
            self.weights += step * error * row
            self.bias += step * error
            squared = error * error
            if math.isnan(self.mean_squared_error):
                self.mean_squared_error = squared
            else:
                self.mean_squared_error += self.ERROR_AVERAGING * (
                    squared - self.mean_squared_error
                )
            self._trained += 1

    def estimate(self, histogram: np.ndarray) -> Estimate:
        row = self._check_row(histogram)
        if self._trained == 0:
            return NO_ESTIMATE
        return Estimate(float(self.weights @ row) + self.bias, math.sqrt(self.mean_squared_error))

    def estimate_many(self, histograms: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rows = self._check_rows(histograms)
        if self._trained == 0:
            nan = np.full(rows.shape[0], math.nan)
            return nan, nan.copy()
        return rows @ self.weights + self.bias, np.full(
            rows.shape[0], math.sqrt(self.mean_squared_error)
        )

    @property
    def training_samples(self) -> int:
        return self._trained

    def parameters(self) -> dict[str, Any]:
        return {'learning_rate': self.learning_rate}

    def _retune(self, name: str, value: Any) -> None:
        if name != 'learning_rate':
            super()._retune(name, value)
        self.learning_rate = float(LEARNING_RATE.checked(value))

    def state(self) -> dict[str, np.ndarray]:
        return {
            'weights': self.weights.copy(),
            'bias': np.array([self.bias]),
            'mean_squared_error': np.array(
                [0.0 if math.isnan(self.mean_squared_error) else self.mean_squared_error]
            ),
            'trained': np.array([float(self._trained)]),
        }

    def _load_validated_state(self, state: dict[str, np.ndarray]) -> None:
        try:
            weights = np.asarray(state['weights'], dtype=np.float64).reshape(-1)
            bias = float(np.asarray(state['bias']).reshape(-1)[0])
            mse = float(np.asarray(state['mean_squared_error']).reshape(-1)[0])
            trained = int(np.asarray(state['trained']).reshape(-1)[0])
        except (KeyError, IndexError) as exc:
            raise LearnerError(f'widrow_hoff state is incomplete: {exc}') from exc
        if weights.size != self.num_bins or trained < 0 or mse < 0:
            raise LearnerError('widrow_hoff state has the wrong shape or negative values')
        self.weights, self.bias, self._trained = weights.copy(), bias, trained
        self.mean_squared_error = mse if trained > 0 else math.nan


class _KnnBase(Learner):
    """Shared k-NN estimate over the points in self._points[:n] / self._labels[:n]."""

    def __init__(self, num_bins: int, k: int = DEFAULT_K) -> None:
        super().__init__(num_bins)
        self.k = int(K.checked(k))
        self._shape = (self.num_bins,)

    @abstractmethod
    def _stored(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Views of (points, labels, squared norms) of the stored points."""

    def _retune(self, name: str, value: Any) -> None:
        if name != 'k':
            super()._retune(name, value)
        self.k = int(K.checked(value))

    def estimate(self, histogram: np.ndarray) -> Estimate:
        # The per-frame hot path, a handful of numpy calls: a float64 row of the right shape
        # skips conversion; the scores |p|² - 2 p·x (|x - p|² up to the constant |x|², which
        # does not change the ranking) take one matrix-vector product and one in-place sum,
        # and p·(-2x) equals -2 (p·x) exactly (a power-of-two scale), so they are bit for
        # bit those of the straightforward `norms - 2.0 * (points @ row)`. The neighbours
        # are the k lowest scores as argpartition picks them, summed in its order: any
        # other selection (one argmin per neighbour measured no faster here) would sum
        # them in another order and so move the mean by a rounding (test_core_fast_paths).
        row = histogram
        if type(row) is not np.ndarray or row.dtype is not _FLOAT64 or row.shape != self._shape:
            row = self._check_row(row)
        points, labels, norms = self._stored()
        count = labels.shape[0]
        if count == 0:
            return NO_ESTIMATE
        scores = points.dot(row * -2.0)
        scores += norms
        k = self.k
        if count > k:
            chosen = labels[scores.argpartition(k - 1)[:k]].tolist()
        else:
            chosen = labels.tolist()
        size = len(chosen)
        mean = sum(chosen) / size
        spread = math.sqrt(sum([(value - mean) ** 2 for value in chosen]) / size)
        return Estimate(mean, spread)

    def estimate_many(self, histograms: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rows = self._check_rows(histograms)
        points, labels, norms = self._stored()
        if labels.shape[0] == 0:
            nan = np.full(rows.shape[0], math.nan)
            return nan, nan.copy()
        k = min(self.k, labels.shape[0])
        distances = np.empty(rows.shape[0])
        spreads = np.empty(rows.shape[0])
        for start in range(0, rows.shape[0], 256):
            block = rows[start : start + 256]
            scores = norms[None, :] - 2.0 * (block @ points.T)
            if labels.shape[0] > k:
                nearest = np.argpartition(scores, k - 1, axis=1)[:, :k]
            else:
                nearest = np.broadcast_to(np.arange(k), (block.shape[0], k))
            chosen = labels[nearest]
            distances[start : start + 256] = chosen.mean(axis=1)
            spreads[start : start + 256] = chosen.std(axis=1)
        return distances, spreads

    @property
    def training_samples(self) -> int:
        return int(self._stored()[1].shape[0])

    def state(self) -> dict[str, np.ndarray]:
        points, labels, _ = self._stored()
        return {'points': points.copy(), 'labels': labels.copy()}

    def _state_arrays(self, state: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        try:
            points = np.asarray(state['points'], dtype=np.float64)
            labels = np.asarray(state['labels'], dtype=np.float64).reshape(-1)
        except KeyError as exc:
            raise LearnerError(f'{self.kind} state lacks {exc}') from exc
        if points.size == 0:
            points = points.reshape(0, self.num_bins)
        if points.ndim != 2 or points.shape[1] != self.num_bins:
            raise LearnerError(f'{self.kind} points must be (M, {self.num_bins})')
        if points.shape[0] != labels.size:
            raise LearnerError(f'{self.kind} has {points.shape[0]} points, {labels.size} labels')
        if self.capacity and labels.size > self.capacity:
            raise LearnerError(f'{self.kind} state holds more than capacity {self.capacity}')
        return points, labels


class KnnLearner(_KnnBase):
    """k-NN over every labelled histogram (memory grows with every near collision)."""

    kind = 'knn'

    def __init__(self, num_bins: int, k: int = DEFAULT_K) -> None:
        super().__init__(num_bins, k)
        self.reset()

    def reset(self) -> None:
        self._points = np.empty((64, self.num_bins))
        self._labels = np.empty(64)
        self._norms = np.empty(64)
        self._count = 0

    def _stored(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = self._count
        return self._points[:n], self._labels[:n], self._norms[:n]

    def _learn_validated(self, histograms: np.ndarray, labels: np.ndarray) -> None:
        needed = self._count + labels.size
        if needed > self._labels.size:
            size = max(needed, 2 * self._labels.size)
            self._points = np.resize(self._points, (size, self.num_bins))
            self._labels = np.resize(self._labels, size)
            self._norms = np.resize(self._norms, size)
        self._points[self._count : needed] = histograms
        self._labels[self._count : needed] = labels
        self._norms[self._count : needed] = np.einsum('ij,ij->i', histograms, histograms)
        self._count = needed

    def parameters(self) -> dict[str, Any]:
        return {'k': self.k}

    def _load_validated_state(self, state: dict[str, np.ndarray]) -> None:
        points, labels = self._state_arrays(state)
        self.reset()
        self._learn_validated(points, labels)


class KnnFifoLearner(_KnnBase):
    """k-NN over the most recent `capacity` histograms; the oldest are dropped."""

    kind = 'knn_fifo'

    def __init__(self, num_bins: int, k: int = DEFAULT_K, capacity: int = DEFAULT_CAPACITY):
        super().__init__(num_bins, k)
        self._capacity = int(CAPACITY.checked(capacity))
        self.reset()

    @property
    def capacity(self) -> int:
        return self._capacity

    def reset(self) -> None:
        self._points = np.zeros((self._capacity, self.num_bins))
        self._labels = np.zeros(self._capacity)
        self._norms = np.zeros(self._capacity)
        self._next = 0  # slot the next sample goes to
        self._count = 0

    def _stored(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        # Order does not matter for k-NN, so the ring is used as it lies.
        n = self._count
        return self._points[:n], self._labels[:n], self._norms[:n]

    def _learn_validated(self, histograms: np.ndarray, labels: np.ndarray) -> None:
        if labels.size > self._capacity:  # only the newest `capacity` can survive
            histograms, labels = histograms[-self._capacity :], labels[-self._capacity :]
        slots = (self._next + np.arange(labels.size)) % self._capacity
        self._points[slots] = histograms
        self._labels[slots] = labels
        self._norms[slots] = np.einsum('ij,ij->i', histograms, histograms)
        self._next = int((self._next + labels.size) % self._capacity)
        self._count = min(self._count + int(labels.size), self._capacity)

    def state(self) -> dict[str, np.ndarray]:
        """Points oldest first, so a reloaded store drops the same ones next."""
        if self._count < self._capacity:
            order = np.arange(self._count)
        else:
            order = (self._next + np.arange(self._capacity)) % self._capacity
        return {'points': self._points[order].copy(), 'labels': self._labels[order].copy()}

    def parameters(self) -> dict[str, Any]:
        return {'k': self.k, 'capacity': self._capacity}

    def _load_validated_state(self, state: dict[str, np.ndarray]) -> None:
        points, labels = self._state_arrays(state)
        self.reset()
        self._learn_validated(points, labels)


class ClusteredStore:
    """At most `capacity` (histogram, label) points, kept by merging similar pairs.

    Rule (paper §III-B.3, as the firmware applies it per near collision): a batch of B new
    points is added, then as many merges as needed to get back to capacity, each taking
    the closest remaining pair (Euclidean) of points not yet paired in this batch --
    greedy disjoint closest pairs, one per new sample -- and replacing it by the average
    of the two histograms and of the two labels.

    Incremental: every point keeps its nearest neighbour (nn, squared nn_dist), so the
    closest pair is found among n candidate edges instead of n²/2 pairs. Only the new
    points, the merged points, and points whose neighbour was used get their row of
    distances recomputed: O((B + affected)·n·R) per batch instead of O(B·n²·R).
    """

    def __init__(
        self,
        num_bins: int,
        capacity: int = DEFAULT_CAPACITY,
        label_weight: float = DEFAULT_LABEL_WEIGHT,
        merge: str = DEFAULT_MERGE,
        pairing: str = DEFAULT_PAIRING,
    ) -> None:
        self.num_bins = int(num_bins)
        self.capacity = int(CLUSTERED_CAPACITY.checked(capacity))
        self.label_weight = float(LABEL_WEIGHT.checked(label_weight))
        self.merge_rule = str(MERGE.checked(merge))
        self.pairing = str(PAIRING.checked(pairing))
        self.clear()

    def clear(self) -> None:
        """Empty the store."""
        self._allocate(self.capacity + 64)
        self.count = 0
        self.merges = 0

    def _allocate(self, size: int) -> None:
        self._work = np.empty((3, 0))  # see _scratch
        self.points = np.zeros((size, self.num_bins))
        self.labels = np.zeros(size)
        self.weights = np.zeros(size)  # how many original samples a point stands for
        self.norms = np.zeros(size)
        self.nn = np.full(size, -1, dtype=np.intp)
        self.nn_dist = np.full(size, np.inf)

    def _grow(self, size: int) -> None:
        old = (self.points, self.labels, self.weights, self.norms, self.nn, self.nn_dist)
        n = self.count
        self._allocate(size)
        for target, source in zip(
            (self.points, self.labels, self.weights, self.norms, self.nn, self.nn_dist),
            old,
            strict=True,
        ):
            target[:n] = source[:n]

    def _scratch(self, rows: int, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Three (rows, n) work arrays, reused from call to call: a fresh array of a few
        hundred kB per term cost more (page faults of new memory) than the arithmetic."""
        size = rows * n
        if self._work.shape[1] < size:
            self._work = np.empty((3, max(size, 2 * self._work.shape[1])))
        work = self._work
        return (
            work[0, :size].reshape(rows, n),
            work[1, :size].reshape(rows, n),
            work[2, :size].reshape(rows, n),
        )

    def _distances(self, rows: np.ndarray, n: int, block: np.ndarray | None = None) -> np.ndarray:
        """Squared distances from the points at `rows` to the first n points (with the
        label term (label_weight · Δlabel)² when label_weight > 0); with `block` (the
        same index array as `rows`), to those points only: the (rows, rows) block.

        The result is a view of the store's work arrays: valid until the next call. In
        place, in the order of (|a|² + |b|²) - 2 a·b (+ (w Δlabel)²) · ward factor: bit
        for bit the straightforward expression (pinned in test_core_fast_paths).
        """
        columns: Any = slice(0, n) if block is None else block
        size = n if block is None else block.size
        dists, products, extra = self._scratch(rows.size, size)
        # (-2a)·b is -2 (a·b) exactly (a power-of-two scale): the factor goes on the small
        # operand instead of a pass over the (rows, n) products.
        np.matmul(self.points[rows] * -2.0, self.points[columns].T, out=products)
        np.add.outer(self.norms[rows], self.norms[columns], out=dists)
        dists += products
        if self.label_weight > 0:
            np.subtract.outer(self.labels[rows], self.labels[columns], out=extra)
            extra *= self.label_weight
            np.multiply(extra, extra, out=extra)
            dists += extra
        if self.merge_rule == 'ward':
            # What a merge costs: the growth of the squared error around the cluster means,
            # w_i·w_j/(w_i + w_j)·|x_i − x_j|², so large clusters stop absorbing everything.
            mine, theirs = self.weights[rows], self.weights[columns]
            if rows.size >= _GROUPED_ROWS:
                values, which = np.unique(mine, return_inverse=True)
            if rows.size >= _GROUPED_ROWS and 4 * values.size <= rows.size:
                # Few distinct weights among the rows (a new batch: all 1): the factors of
                # each weight once, from the same operands, so the same values.
                table = np.multiply.outer(values, theirs)
                table /= np.add.outer(values, theirs)
                if values.size == 1:
                    dists *= table[0]
                else:
                    dists *= table[which.reshape(-1)]
            else:
                np.multiply.outer(mine, theirs, out=extra)
                np.add.outer(mine, theirs, out=products)
                extra /= products
                dists *= extra
        np.maximum(dists, 0.0, out=dists)
        if block is None:
            dists[np.arange(rows.size), rows] = np.inf
        else:
            np.fill_diagonal(dists, np.inf)
        return dists

    def insert(self, histogram: np.ndarray, label: float) -> None:
        """Insert one point (a batch of one)."""
        self.insert_batch(np.asarray(histogram, dtype=np.float64)[None, :], np.array([label]))

    def insert_batch(self, histograms: np.ndarray, labels: np.ndarray) -> None:
        """Add a batch of points, then merge greedy disjoint closest pairs down to capacity."""
        batch = int(labels.shape[0])
        if batch == 0:
            return
        if batch > self.capacity:  # keeps n <= 2·capacity, so enough disjoint pairs exist
            for first in range(0, batch, self.capacity):
                chunk = slice(first, first + self.capacity)
                self.insert_batch(histograms[chunk], labels[chunk])
            return
        start = self.count
        n = start + batch
        if n > self.points.shape[0]:
            self._grow(n + 64)
        new = np.arange(start, n)
        self.points[start:n] = histograms
        self.labels[start:n] = labels
        self.weights[start:n] = 1.0
        self.norms[start:n] = np.einsum('ij,ij->i', histograms, histograms)
        self.count = n
        if n == 1:
            self.nn[0], self.nn_dist[0] = -1, np.inf
            return
        dists = self._distances(new, n)
        self.nn[new] = dists.argmin(axis=1)
        self.nn_dist[new] = dists[np.arange(batch), self.nn[new]]
        if start:
            # Old points that now have a new point as nearest neighbour.
            column_best = dists[:, :start].min(axis=0)
            closer = np.flatnonzero(column_best < self.nn_dist[:start])
            if closer.size:
                self.nn[closer] = start + dists[:, closer].argmin(axis=0)
                self.nn_dist[closer] = column_best[closer]
        excess = n - self.capacity
        if excess > 0 and self.pairing == 'sequential':
            for _ in range(excess):  # the closest pair each time, merged points included
                keep, drop = self.closest_pair()
                self._merge(np.array([keep]), np.array([drop]), self.count)
        elif excess > 0:
            self._merge(*self._greedy_pairs(n, excess), n)

    def _greedy_pairs(self, n: int, wanted: int) -> tuple[np.ndarray, np.ndarray]:
        """`wanted` disjoint pairs (keep < drop), each the closest pair among points not yet
        paired: the first `wanted` edges of the greedy matching, found without a Python round
        per pair.

        Greedy takes edges in increasing cost, so an edge of cost at most θ joins two points
        whose nearest-neighbour cost is at most θ: the greedy edges up to θ are those of the
        greedy matching of the points with nn_dist <= θ alone, over their edges <= θ. So the
        `candidates` points of least nn_dist (θ: the largest of theirs) get one block of
        pairwise costs, matched in rounds of mutual nearest neighbours (every such pair is
        a greedy edge; see _block_matching), and the `wanted` cheapest matched edges are the
        answer once there are that many; else the block doubles (all n points at most).
        """
        nn_dist = self.nn_dist[:n]
        candidates = min(n, max(3 * wanted, 32))
        while True:
            if candidates >= n:
                rows = np.arange(n)
                theta = math.inf
            else:
                rows = np.argpartition(nn_dist, candidates - 1)[:candidates]
                rows.sort()
                theta = float(nn_dist[rows].max())
            first, second, cost = _block_matching(self._distances(rows, n, rows), theta)
            if first.size >= wanted or candidates >= n:
                break
            candidates *= 2
        chosen = np.argsort(cost, kind='stable')[:wanted]
        a, b = rows[first[chosen]], rows[second[chosen]]
        return np.minimum(a, b), np.maximum(a, b)

    def _merge(self, keep: np.ndarray, drop: np.ndarray, n: int) -> None:
        """Merge each point `drop[i]` into `keep[i]` (disjoint pairs), compact the store and
        restore every point's nearest neighbour."""
        points, nn, weights = self.points, self.nn, self.weights
        if self.merge_rule in ('weighted', 'ward'):
            share = weights[keep] / (weights[keep] + weights[drop])
        else:
            share = np.full(keep.size, 0.5)
        points[keep] = share[:, None] * points[keep] + (1.0 - share[:, None]) * points[drop]
        self.labels[keep] = share * self.labels[keep] + (1.0 - share) * self.labels[drop]
        weights[keep] += weights[drop]
        self.norms[keep] = np.einsum('ij,ij->i', points[keep], points[keep])
        changed = np.zeros(n, dtype=bool)
        changed[keep] = True
        changed[drop] = True
        # Points whose neighbour was merged or dropped need a fresh search.
        affected: np.ndarray = changed[nn[:n]] & ~changed[:n]  # a mask, then its indices
        affected[keep] = True
        survivors = np.ones(n, dtype=bool)
        survivors[drop] = False
        remap = np.cumsum(survivors) - 1
        order = np.flatnonzero(survivors)
        m = order.size
        for array in (self.points, self.labels, self.weights, self.norms, self.nn_dist):
            array[:m] = array[order]
        nn[:m] = remap[nn[order]]
        affected = np.flatnonzero(affected[order])
        merged = remap[keep]
        self.count = m
        self.merges += int(keep.size)
        self.nn[m:n] = -1
        self.nn_dist[m:n] = np.inf
        if m < 2:
            self.nn[:m], self.nn_dist[:m] = -1, np.inf
            return
        dists = self._distances(affected, m)
        nn[affected] = dists.argmin(axis=1)
        self.nn_dist[affected] = dists[np.arange(affected.size), nn[affected]]
        # Everyone else keeps a valid neighbour unless a merged point is now closer.
        merged_rows = dists[np.searchsorted(affected, merged)]
        column_best = merged_rows.min(axis=0)
        closer = np.flatnonzero(column_best < self.nn_dist[:m])
        if closer.size:
            nn[closer] = merged[merged_rows[:, closer].argmin(axis=0)]
            self.nn_dist[closer] = column_best[closer]

    def closest_pair(self) -> tuple[int, int]:
        """Indices (i < j) of the two most similar stored points."""
        if self.count < 2:
            raise LearnerError('need at least two points for a pair')
        first = int(self.nn_dist[: self.count].argmin())
        second = int(self.nn[first])
        return (first, second) if first < second else (second, first)

    def rebuild_neighbours(self) -> None:
        """Recompute the nearest-neighbour table from scratch (after loading a file)."""
        n = self.count
        self.nn[:] = -1
        self.nn_dist[:] = np.inf
        if n < 2:
            return
        self.norms[:n] = np.einsum('ij,ij->i', self.points[:n], self.points[:n])
        rows = np.arange(n)
        dists = self._distances(rows, n)
        self.nn[:n] = dists.argmin(axis=1)
        self.nn_dist[:n] = dists[rows, self.nn[:n]]
        self._work = np.empty((3, 0))  # n × n work arrays: not kept for the small inserts


def _block_matching(costs: np.ndarray, limit: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The greedy matching of a square block of pair costs over its edges <= `limit`:
    (first, second, cost) of each matched pair, in rounds without a Python step per pair.

    Each round pairs every two points that are each other's cheapest remaining partner:
    no cheaper edge touches either, so greedy (cheapest edge first) takes that pair too,
    whatever it does elsewhere. Ties go to the lower index (argmin), which makes the
    cheapest remaining edge always such a pair, so every round pairs at least one. The
    block is made symmetric first (the product's rounding may differ by an ulp between
    (i, j) and (j, i)); it is overwritten.
    """
    np.minimum(costs, costs.T, out=costs)
    if math.isfinite(limit):
        costs[costs > limit] = np.inf
    size = costs.shape[0]
    order = np.arange(size)
    best = costs.argmin(axis=1)
    best_cost = costs[order, best]
    alive = np.isfinite(best_cost)
    firsts, seconds, values = [], [], []
    while alive.any():
        points = np.flatnonzero(alive)
        partners = best[points]
        mutual = points[(best[partners] == points) & (points < partners)]
        others = best[mutual]
        firsts.append(mutual)
        seconds.append(others)
        values.append(best_cost[mutual])
        alive[mutual] = alive[others] = False
        costs[:, mutual] = np.inf
        costs[:, others] = np.inf
        # Rows whose cheapest partner was just paired look again among the rest.
        again = np.flatnonzero(alive & ~alive[best])
        if again.size:
            best[again] = costs[again].argmin(axis=1)
            best_cost[again] = costs[again, best[again]]
            alive[again] = np.isfinite(best_cost[again])
    if not firsts:
        empty = np.empty(0, dtype=np.intp)
        return empty, empty, np.empty(0)
    return np.concatenate(firsts), np.concatenate(seconds), np.concatenate(values)


class KnnClusteredLearner(_KnnBase):
    """k-NN over at most `capacity` points kept by merging the most similar pairs."""

    kind = 'knn_clustered'

    def __init__(
        self,
        num_bins: int,
        k: int = DEFAULT_K,
        capacity: int = DEFAULT_CAPACITY,
        label_weight: float = DEFAULT_LABEL_WEIGHT,
        merge: str = DEFAULT_MERGE,
        pairing: str = DEFAULT_PAIRING,
    ):
        super().__init__(num_bins, k)
        self.store = ClusteredStore(num_bins, capacity, label_weight, merge, pairing)

    @property
    def capacity(self) -> int:
        return self.store.capacity

    def reset(self) -> None:
        self.store.clear()

    @property
    def training_samples(self) -> int:
        return self.store.count

    def _stored(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = self.store.count
        return self.store.points[:n], self.store.labels[:n], self.store.norms[:n]

    def _learn_validated(self, histograms: np.ndarray, labels: np.ndarray) -> None:
        self.store.insert_batch(histograms, labels)

    def _retune(self, name: str, value: Any) -> None:
        store = self.store
        if name == 'label_weight':
            store.label_weight = float(LABEL_WEIGHT.checked(value))
        elif name == 'merge':
            store.merge_rule = str(MERGE.checked(value))
        elif name == 'pairing':
            store.pairing = str(PAIRING.checked(value))
            return  # which pairs a batch takes: the neighbour table does not depend on it
        else:
            super()._retune(name, value)
            return
        store.rebuild_neighbours()  # the merge cost changed, so did every nearest neighbour

    def parameters(self) -> dict[str, Any]:
        return {
            'k': self.k,
            'capacity': self.store.capacity,
            'label_weight': self.store.label_weight,
            'merge': self.store.merge_rule,
            'pairing': self.store.pairing,
        }

    def state(self) -> dict[str, np.ndarray]:
        n = self.store.count
        return {
            'points': self.store.points[:n].copy(),
            'labels': self.store.labels[:n].copy(),
            'weights': self.store.weights[:n].copy(),
        }

    def _load_validated_state(self, state: dict[str, np.ndarray]) -> None:
        points, labels = self._state_arrays(state)
        weights = np.asarray(state.get('weights', np.ones(labels.size)), dtype=np.float64)
        if weights.shape != labels.shape or np.any(weights <= 0):
            raise LearnerError('knn_clustered weights must be positive, one per point')
        store = self.store
        store.clear()
        n = labels.size
        store.points[:n] = points
        store.labels[:n] = labels
        store.weights[:n] = weights
        store.count = n
        store.rebuild_neighbours()


_LEARNER_CLASSES: dict[str, type[Learner]] = {
    'widrow_hoff': WidrowHoffLearner,
    'knn': KnnLearner,
    'knn_fifo': KnnFifoLearner,
    'knn_clustered': KnnClusteredLearner,
}


def make_learner(kind: str, num_bins: int, **parameters: Any) -> Learner:
    """Create a learner by name (knn_clustered | knn | knn_fifo | widrow_hoff)."""
    checked = checked_parameters(kind, parameters)  # ConfigurationError for an unknown kind
    return _LEARNER_CLASSES[kind](num_bins, **checked)
