"""The estimator surface every strategy implements (scikit-learn's, kept small).

A strategy learns from batches of frozen features with labels and a domain (``partial_fit``),
is told when an experience ends (``end_experience``, which calls ``finalise``) and scores
classes for a domain (``decision_function``; higher is better, ``-inf`` for a class it cannot
predict there). Parameters are set in ``__init__``, checked against the class's declared
``parameter_constraints`` before it runs and never changed by learning; learned state lives in
attributes ending with ``_`` and is saved as safetensors (arrays) plus JSON (parameters), so a
saved model loads without executing code. Getters (``classes_``, ``state_arrays``,
``memory_bytes``, ``finalised``) compute nothing expensive and change nothing.

scikit-learn manners: ``get_params(deep=...)`` and ``set_params`` make
``sklearn.base.clone`` work, and ``fit``, ``predict`` and ``score`` take the domain as a
keyword that defaults to :data:`DEFAULT_DOMAIN`, so on one domain a strategy is an ordinary
classifier for ``cross_val_score``, ``GridSearchCV`` or a ``Pipeline``. scikit-learn itself is
imported only inside ``__sklearn_tags__``, never when clfusion starts.
"""

from __future__ import annotations

import inspect
import json
from abc import ABCMeta, abstractmethod
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar
from urllib.parse import quote, unquote

import numpy as np

from clfusion.core import capabilities
from clfusion.core.errors import DataError, UsageError
from clfusion.core.files import atomic_write
from clfusion.core.params import Constraint

#: the largest feature magnitude :func:`check_features` accepts (float32's largest value)
FEATURE_MAX = float(np.finfo(np.float32).max)


def check_features(X: Any, *, n_features: int | None = None, what: str = "X") -> np.ndarray:
    """Validate a 2-D finite float batch at the edge, once, with one clear message."""
    arr = np.asarray(X, dtype=np.float64)
    if arr.ndim != 2:
        raise DataError(f"{what} must be 2-D (samples x features), got shape {arr.shape}")
    if arr.shape[0] == 0:
        raise DataError(f"{what} has no samples")
    if arr.shape[1] == 0:
        raise DataError(f"{what} has 0 features per sample")
    if not np.all(np.isfinite(arr)):
        raise DataError(f"{what} contains NaN or infinite values")
    # features come from float32 extractors; a larger magnitude is no feature, and squaring
    # it overflows the float64 statistics into inf and NaN scores
    if arr.size and np.abs(arr).max() > FEATURE_MAX:
        raise DataError(f"{what} holds values beyond float32's range (about 3.4e38)")
    if n_features is not None and arr.shape[1] != n_features:
        raise DataError(
            f"{what} has {arr.shape[1]} features, this domain was learned with {n_features}"
        )
    return arr


def check_labels(y: Any, n: int) -> np.ndarray:
    """Validate integer class labels matching a batch of ``n`` samples."""
    arr = np.asarray(y)
    if arr.ndim != 1 or arr.shape[0] != n:
        raise DataError(f"y must be 1-D with {n} labels, got shape {arr.shape}")
    if not np.issubdtype(arr.dtype, np.integer):
        raise DataError("y must hold integer class indices")
    return arr.astype(np.int64)


def class_scores(values: np.ndarray, classes: Any, all_classes: np.ndarray) -> np.ndarray:
    """Scores over ``all_classes`` (sorted) from ``values``, whose columns are ``classes``;
    ``-inf`` for every other class (one the scored domain has not learned)."""
    out = np.full((values.shape[0], all_classes.size), -np.inf)
    out[:, np.searchsorted(all_classes, np.asarray(classes, dtype=np.int64))] = values
    return out


#: the domain ``fit``, ``predict`` and ``score`` use when none is named (scikit-learn tooling
#: calls them with ``X`` and ``y`` only)
DEFAULT_DOMAIN = "default"

#: saved-state names of per-domain arrays: ``domain|<position>|<quoted domain>|<name>``
DOMAIN_KEY = "domain"


def flatten_state(
    domains: dict[str, dict[str, np.ndarray]], shared: dict[str, np.ndarray] | None = None
) -> dict[str, np.ndarray]:
    """Per-domain arrays ``{domain: {name: array}}`` and ``shared`` ones as one flat mapping
    of safetensors names (the one scheme every built-in strategy saves with). The domain's
    position is part of the name, so :func:`parse_state` gives the domains back in order."""
    out = dict(shared or {})
    for i, (domain, arrays) in enumerate(domains.items()):
        prefix = f"{DOMAIN_KEY}|{i}|{quote(domain, safe='')}|"
        out.update({prefix + name: value for name, value in arrays.items()})
    return out


def parse_state(
    arrays: dict[str, np.ndarray],
) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, np.ndarray]]:
    """The inverse of :func:`flatten_state`: ``(domains, shared)``."""
    found: dict[tuple[int, str], dict[str, np.ndarray]] = {}
    shared = {}
    for key, value in arrays.items():
        if key.startswith(DOMAIN_KEY + "|"):
            _, i, domain, name = key.split("|", 3)
            found.setdefault((int(i), unquote(domain)), {})[name] = value
        else:
            shared[key] = value
    return {domain: found[(i, domain)] for i, domain in sorted(found)}, shared


class _Checked(ABCMeta):
    """Checks a strategy's parameters before its ``__init__`` runs (the one place)."""

    def __call__(cls, *args: Any, **kwargs: Any) -> Any:
        try:
            bound = inspect.signature(cls.__init__).bind(None, *args, **kwargs)
        except TypeError:  # a wrong call: let Python say what is wrong with it
            return super().__call__(*args, **kwargs)
        bound.apply_defaults()
        values = dict(list(bound.arguments.items())[1:])  # all but ``self``
        cls.check_params(values)
        return super().__call__(*args, **kwargs)


class Strategy(metaclass=_Checked):
    """Base class of a continual-learning strategy over frozen features.

    Subclasses set ``name`` and ``description``, take their parameters as keyword arguments
    of ``__init__`` (stored under the same names), declare what each accepts in
    ``parameter_constraints`` and implement the abstract methods.

    Finalising: a strategy may defer work to the end of an experience (inverting covariances,
    building prototypes, training a network or an SVC). :meth:`finalise` does that work for
    every row learned so far; :meth:`end_experience` calls it, so a runner that ends each
    experience never calls it itself. Predicting or saving while rows are not finalised
    (:attr:`finalised` is false) raises a one-line ``UsageError`` instead of training
    behind the caller's back: to predict in the middle of an experience, call
    :meth:`finalise` first.

    Two declared capabilities change what the runner hands a strategy (``docs/strategies.md``):

    * ``fuses_domains``: the strategy learns from observations of all modalities at once. The
      runner pairs the rows of all domains (:mod:`clfusion.experiment.pairing`: by shared group,
      else by
      class, seeded) and hands every experience, whatever its domain, the observations of that
      experience's classes as one row each, the domains' features concatenated in stream
      order; it calls :meth:`set_fused_layout` once first with each domain's width. Every
      evaluation (per-domain ``a_t``, the accuracy matrix, ``final``, ``fused``) is on fused
      test observations, the domain naming only which classes count as learned.
    * ``uses_inputs``: the strategy learns from the modalities' prepared inputs (what the
      extractors take), not from frozen features. The runner calls :meth:`set_extractors`
      once with each domain's pre-trained extractor, which the strategy must not change, and
      hands input rows everywhere it would hand features.
    """

    name: ClassVar[str] = ""
    description: ClassVar[str] = ""
    #: what each ``__init__`` parameter accepts (:mod:`clfusion.core.params`), checked in
    #: :meth:`check_params` before ``__init__`` runs
    parameter_constraints: ClassVar[dict[str, Constraint]] = {}
    #: True if it learns from paired observations of all domains (see the class docstring).
    fuses_domains: ClassVar[bool] = False
    #: True if it learns from prepared inputs and the pre-trained extractors.
    uses_inputs: ClassVar[bool] = False
    #: Rough cost of one run, against a prototype strategy's 1: ``bench --jobs`` starts the
    #: costliest runs first, so that no long run is left alone at the end.
    relative_cost: ClassVar[float] = 1.0
    #: How many intra-layer blocks ``k`` of each extractor the strategy learns from (the
    #: features of the last ``k`` blocks); the runner reads ``strategy.layers``. A strategy
    #: with a ``layers`` parameter stores it under this name; others learn from the last block.
    layers: int = 1
    #: The seed rule: a strategy that draws random numbers takes a ``seed`` parameter; when it
    #: is ``None``, :meth:`for_stream_seed` gives it the stream seed, so seeds vary its
    #: initialisation as well as the stream. ``clfusion bench`` builds every run that way.
    seed: int | None = None

    @classmethod
    def for_stream_seed(cls, params: dict[str, Any], seed: int) -> Strategy:
        """A fresh strategy for one stream ``seed``, by the seed rule above."""
        if "seed" in cls.param_names() and params.get("seed") is None:
            return cls.from_params({**params, "seed": seed})
        return cls.from_params(params)

    # -- parameters -----------------------------------------------------------------------
    @classmethod
    def param_names(cls) -> list[str]:
        sig = inspect.signature(cls.__init__)
        return [p for p in sig.parameters if p != "self"]

    def get_params(self, deep: bool = True) -> dict[str, Any]:
        """The ``__init__`` parameters as stored (scikit-learn's; a strategy holds no nested
        estimators, so ``deep`` changes nothing)."""
        return {p: getattr(self, p) for p in self.param_names()}

    def set_params(self, **params: Any) -> Strategy:
        """Change parameters (scikit-learn's), checked as ``__init__``'s are: an unknown name
        or a refused value is a one-line ``UsageError`` and changes nothing."""
        unknown = sorted(set(params) - set(self.param_names()))
        if unknown:
            raise UsageError(
                f"strategy {self.name!r} has no parameter {unknown[0]!r} "
                f"(parameters: {', '.join(self.param_names()) or 'none'})"
            )
        type(self).check_params({**self.get_params(), **params})
        for pname, value in params.items():
            setattr(self, pname, value)
        return self

    @classmethod
    def check_params(cls, params: dict[str, Any]) -> None:
        """Check every parameter (defaults filled in) against ``parameter_constraints``, with
        a one-line ``UsageError``. A strategy with rules between parameters extends this,
        calling ``super().check_params(params)`` first."""
        for pname, constraint in cls.parameter_constraints.items():
            if pname in params and not constraint.accepts(params[pname]):
                raise UsageError(
                    f"{cls.name or cls.__name__} {pname} {constraint.phrase()}, "
                    f"got {params[pname]!r}"
                )

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> Strategy:
        """Build from user-supplied parameters, rejecting unknown names with one line."""
        unknown = sorted(set(params) - set(cls.param_names()))
        if unknown:
            raise UsageError(
                f"strategy {cls.name!r} has no parameter {unknown[0]!r} "
                f"(parameters: {', '.join(cls.param_names()) or 'none'})"
            )
        return cls(**params)

    # -- what the runner hands over once, for the declared capabilities --------------------
    def set_fused_layout(self, dims: dict[str, int]) -> None:
        """``fuses_domains``: each row will be ``[x_1 | x_2 | ...]``, the features of the
        domains in the order and with the widths of ``dims``."""
        return None

    def set_extractors(self, extractors: dict[str, Any]) -> None:
        """``uses_inputs``: each domain's pre-trained
        :class:`~clfusion.experiment.extractor.Extractor`
        (shared with every other run: copy before changing it)."""
        return None

    # -- learning -------------------------------------------------------------------------
    @abstractmethod
    def partial_fit(self, X: np.ndarray, y: np.ndarray, domain: str) -> Strategy:
        """Learn from one batch of labelled features of ``domain``."""

    def partial_fit_unlabeled(self, X: np.ndarray, domain: str) -> np.ndarray:
        """Learn from one batch of unlabelled features of the current experience of ``domain``.

        Returns one pseudo-label per row: the class the strategy learned that row as, or -1
        where it rejected the row. The runner compares them with labels it kept hidden, so it
        can report how many were accepted and how many were right. Default: reject all.
        """
        return np.full(np.asarray(X).shape[0], -1, dtype=np.int64)

    def kept_pseudo_labels(self) -> np.ndarray | None:
        """After ``end_experience``: for every unlabeled row offered in that experience, in
        offer order, the pseudo-label it was finally learned with, -1 where it was dropped.
        For a strategy that decides at the end of the experience which of the rows it
        accepted to learn; the runner then counts those instead of what
        :meth:`partial_fit_unlabeled` returned. Default ``None``: every returned
        pseudo-label was learned as returned."""
        return None

    def end_experience(self, domain: str) -> None:
        """The current experience of ``domain`` is over: :meth:`finalise` (what the runner
        calls at the end of every experience; a strategy may also drop what it held for the
        experience, such as a buffer)."""
        self.finalise()

    def finalise(self) -> None:
        """Bring what prediction and saving read up to date with every row learned so far
        (the work a strategy defers to the end of an experience). Called by
        :meth:`end_experience`; call it directly only to predict or save in the middle of an
        experience. Nothing is learned twice: a second call does nothing."""
        return None

    @property
    def finalised(self) -> bool:
        """Whether every learned row is reflected in what prediction and saving read."""
        return True

    def check_finalised(self, doing: str) -> None:
        """One-line ``UsageError`` if rows are not finalised, before ``doing`` something."""
        if not self.finalised:
            raise UsageError(
                f"strategy {self.name!r} has rows not finalised yet: call end_experience "
                f"(or finalise) before {doing}"
            )

    # -- prediction -----------------------------------------------------------------------
    @property
    @abstractmethod
    def classes_(self) -> np.ndarray:
        """Sorted class indices seen in any domain; columns of ``decision_function``."""

    @abstractmethod
    def decision_function(self, X: np.ndarray, domain: str) -> np.ndarray:
        """Scores ``(n_samples, len(classes_))``; higher is better, ``-inf`` where a class is
        unknown in ``domain``."""

    def predict(self, X: np.ndarray, domain: str = DEFAULT_DOMAIN) -> np.ndarray:
        scores = self.decision_function(X, domain)
        return self.classes_[np.argmax(scores, axis=1)]

    def held_out_scores(self, X: np.ndarray, y: np.ndarray, domain: str) -> np.ndarray:
        """Scores ``(n, len(classes_))`` of rows this strategy has learned (with their labels
        ``y``), as a learner that had not seen them would give them: what the fusion's
        temperature is fitted on (:func:`clfusion.experiment.fusion.temperature`), where
        in-sample scores would be too sure of the rows' own classes. This default is the
        in-sample :meth:`decision_function`; a strategy that can take rows back out of what it
        learned (exact statistics) overrides it."""
        return self.decision_function(X, domain)

    # -- scikit-learn tooling on one domain -----------------------------------------------
    _estimator_type = "classifier"  # scikit-learn < 1.6 reads this to stratify its folds

    def fit(self, X: np.ndarray, y: np.ndarray, *, domain: str = DEFAULT_DOMAIN) -> Strategy:
        """Forget everything learned, then learn ``X, y`` as one experience of ``domain``
        (scikit-learn's ``fit``; a stream is learned with ``partial_fit`` and
        ``end_experience``). A strategy that learns from prepared inputs needs the stream's
        extractors, so it has no ``fit``."""
        if capabilities.has(self, "uses_inputs"):
            raise UsageError(
                f"strategy {self.name!r} learns from prepared inputs and extractors; "
                "fit it through clfusion bench or clfusion fit"
            )
        X = check_features(X)
        y = check_labels(y, X.shape[0])
        self._forget()
        if capabilities.has(self, "fuses_domains"):
            self.set_fused_layout({domain: X.shape[1]})
        self.partial_fit(X, y, domain)
        self.end_experience(domain)
        return self

    def _forget(self) -> None:
        """Back to the state ``__init__`` leaves: its attributes anew, and any learned one
        (ending with ``_``) made later dropped; attributes others set (scikit-learn's own
        private ones, in a ``Pipeline``) are kept."""
        fresh = vars(type(self)(**self.get_params()))
        for key in [k for k in vars(self) if k.endswith("_") and k not in fresh]:
            delattr(self, key)
        vars(self).update(fresh)

    def score(self, X: np.ndarray, y: np.ndarray, *, domain: str = DEFAULT_DOMAIN) -> float:
        """Mean accuracy (a fraction, as scikit-learn's ``score``) on ``X, y`` of ``domain``."""
        X = check_features(X)
        y = check_labels(y, X.shape[0])
        return float(np.mean(self.predict(X, domain) == y))

    def __sklearn_tags__(self) -> Any:
        """scikit-learn >= 1.6: a classifier that needs ``y`` (stratified folds in
        ``cross_val_score``)."""
        from sklearn.utils import ClassifierTags, Tags, TargetTags

        return Tags(
            estimator_type="classifier",
            target_tags=TargetTags(required=True),
            classifier_tags=ClassifierTags(),
        )

    # -- state ----------------------------------------------------------------------------
    @abstractmethod
    def state_arrays(self) -> dict[str, np.ndarray]:
        """Learned state as named arrays (what :meth:`save` writes)."""

    @abstractmethod
    def load_state_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        """Restore what :meth:`state_arrays` returned."""

    def resume_state(self) -> dict[str, Any]:
        """What a checkpoint needs beyond :meth:`state_arrays` to continue learning exactly
        as an uninterrupted run would (a random generator's state), as JSON; called at the end
        of an experience (:mod:`clfusion.experiment.resume`). Default: nothing."""
        return {}

    def restore_resume_state(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`resume_state` returned (after :meth:`load_state_arrays`)."""
        return None

    def merge(self, other: Strategy, classes: Mapping[int, int] | None = None) -> None:
        """Add ``other``'s learned state to this one's, as if one learner had seen the rows
        of both (features from the same extractors); ``classes`` maps ``other``'s class
        indices to this one's (default: the same). Only a strategy whose state is sufficient
        statistics can do it exactly: by default a one-line ``UsageError``, so that no merge is
        ever an approximation the user did not ask for."""
        raise UsageError(
            f"strategy {self.name!r} models cannot be merged exactly (its state is not "
            "sufficient statistics of the rows): fit one model on the union of the data"
        )

    def rehearsal_rows(self) -> int | None:
        """Rows of earlier experiences the strategy keeps to learn from again (a rehearsal
        buffer), at the end of the stream; ``None`` for a rehearsal-free strategy (the
        default). results.json records it as ``rehearsal_buffer``, so every comparison table
        tells rehearsal and rehearsal-free results apart."""
        return None

    def memory_bytes(self) -> int:
        """Bytes of learned state kept between experiences (the prototype memory)."""
        return int(sum(a.nbytes for a in self.state_arrays().values()))

    def save(self, path: str | Path) -> None:
        """Write safetensors (:func:`~clfusion.core.files.atomic_write`: never a half-written model
        over a good one); rows not finalised are an error, not silently left out."""
        from safetensors.numpy import save_file

        self.check_finalised("saving")
        arrays = {k: np.ascontiguousarray(v) for k, v in self.state_arrays().items()}
        from clfusion.core import registry

        name = registry.name_of("strategies", type(self))  # mydist:fecam beside the built-in
        meta = {"clfusion_strategy": name, "params": json.dumps(self.get_params())}
        atomic_write(path, lambda tmp: save_file(arrays, str(tmp), metadata=meta))


def load_strategy(path: str | Path, registry: dict[str, type[Strategy]]) -> Strategy:
    """Load a model written by :meth:`Strategy.save`, choosing the class by its stored name."""
    from safetensors import SafetensorError, safe_open
    from safetensors.numpy import load_file

    path = Path(path)
    if not path.is_file():
        raise UsageError(f"no saved model at {path}")
    try:
        with safe_open(str(path), framework="numpy") as fh:
            meta = fh.metadata() or {}
        arrays = load_file(str(path))
    except (SafetensorError, OSError, ValueError) as exc:
        raise DataError(f"{path} is not a clfusion model file ({exc})") from None
    name = meta.get("clfusion_strategy")
    if name not in registry:
        raise DataError(f"{path} was saved by strategy {name!r}, which is not installed")
    strategy = registry[name].from_params(json.loads(meta.get("params", "{}")))
    strategy.load_state_arrays(arrays)
    return strategy
