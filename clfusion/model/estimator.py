"""A scikit-learn estimator over :class:`~clfusion.model.model.Model`, for scikit-learn's tooling.

:class:`Model` is built by a classmethod (``Model.fit(strategy, X=..., y=...)``), so
``sklearn.base.clone``, ``Pipeline`` and ``GridSearchCV`` cannot make one from parameters.
:class:`ContinualClassifier` keeps scikit-learn's contract instead: its constructor stores
parameters only, ``fit`` builds a fresh :class:`Model` in ``model_``, ``partial_fit`` learns more
rows or new classes online (:meth:`Model.learn`), and ``predict``, ``decision_function``,
``score`` and ``classes_`` follow scikit-learn's conventions (sorted ``classes_`` of the labels'
own type; a binary problem's ``decision_function`` is one column). ``X`` is one domain's
samples as one array whose first axis runs over samples (``(n, features)`` for the default
``features`` modality, ``(n, H, W, C)`` images for ``vision``): what scikit-learn can index
and split. Paired observations of several domains and samples of varying length are
:class:`Model`'s, not this class's (``docs/estimator.md``).

:meth:`ContinualClassifier.save` writes :class:`Model`'s bundle (``docs/bundle.md``), with one
history entry that says the labels' dtype and the width of ``X``, and
:meth:`ContinualClassifier.load` gives an estimator back from any one-domain bundle.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from scipy.sparse import issparse
from sklearn.base import BaseEstimator, ClassifierMixin
from sklearn.utils.multiclass import check_classification_targets
from sklearn.utils.validation import check_is_fitted, validate_data

from clfusion.core import registry
from clfusion.core.errors import UsageError
from clfusion.model.model import Model
from clfusion.model.reading import UNKNOWN_QUANTILE

#: the history entry :meth:`ContinualClassifier.fit` adds, read back by ``load``
HISTORY_KEY = "estimator"


class ContinualClassifier(ClassifierMixin, BaseEstimator):
    """One domain's continual classifier with scikit-learn's contract (module docstring).

    Args:
        strategy: a registered strategy name (``clfusion list``) over frozen features.
        params: the strategy's parameters (``None``: its defaults); a dict, so a grid searches
            whole settings (``{"params": [{}, {"layers": 2}]}``).
        modality: the modality of ``X``'s samples; ``features`` uses them as they are.
        domain: the domain's name in the saved model (``None``: the modality's name).
        pretrain: how a trainable modality's extractor is pre-trained. ``shared`` (the
            default here, not :meth:`Model.fit`'s ``disjoint``) carves pre-training rows from
            every class, so every label given is learned, as an estimator's ``classes_`` must
            be; ``disjoint`` keeps whole classes for pre-training only.
        unknown_quantile: share of a class's training rows inside its unknown cut
            (:meth:`predict_unknown`).
        cache: the extractor cache folder (``None``: the user cache dir).
    """

    def __init__(
        self,
        strategy: str = "exfecam",
        params: dict[str, Any] | None = None,
        modality: str = "features",
        domain: str | None = None,
        pretrain: str = "shared",
        unknown_quantile: float = UNKNOWN_QUANTILE,
        cache: str | Path | None = None,
    ) -> None:
        self.strategy = strategy
        self.params = params
        self.modality = modality
        self.domain = domain
        self.pretrain = pretrain
        self.unknown_quantile = unknown_quantile
        self.cache = cache

    # -- learning ---------------------------------------------------------------------------
    def fit(self, X: Any, y: Any) -> ContinualClassifier:
        """Forget what was learned and fit a new :class:`Model` on ``X, y``: every row learns
        (a trainable modality's pre-training rows aside), none is held out."""
        X, y = self._checked(X, y, reset=True)
        model = Model.fit(
            self.strategy,
            X={self._domain: X},
            y=_names(y),
            modalities={self._domain: self.modality},
            params=dict(self.params or {}),
            pretrain_protocol=self.pretrain,
            unknown_quantile=self.unknown_quantile,
            cache=None if self.cache is None else Path(self.cache),
        )
        self.model_, self.labels_dtype_ = model, y.dtype  # only once the fit is done
        self.model_.history.append(
            {HISTORY_KEY: {"labels": self.labels_dtype_.str, "n_features_in": self.n_features_in_}}
        )
        self._columns()
        return self

    def partial_fit(self, X: Any, y: Any, classes: Any = None) -> ContinualClassifier:
        """Learn more rows, of known or new classes, without forgetting (:meth:`Model.learn`);
        the first call fits. ``classes``, scikit-learn's list of every class to come, is
        optional here (a continual learner meets classes as they come); where given, every
        label of ``y`` must be in it. ``classes_`` holds the classes learned so far."""
        first = not hasattr(self, "model_")
        X, y = self._checked(X, y, reset=first)
        self._check_declared(y, classes)
        if first:
            return self.fit(X, y)
        self._check_kind(y)
        self.model_.learn({self._domain: X}, _names(y))
        self._columns()
        return self

    # -- prediction -------------------------------------------------------------------------
    def decision_function(self, X: Any) -> np.ndarray:
        """Class scores ``(n, len(classes_))`` in ``classes_`` order, higher is closer (the
        strategy's raw scores; exfecam: minus the Mahalanobis distance). Two classes give
        scikit-learn's one column, the second class's score minus the first's."""
        scores = self._scores(X)
        return scores[:, 1] - scores[:, 0] if len(self.classes_) == 2 else scores

    def predict(self, X: Any) -> np.ndarray:
        """The best-scoring class of each row, of the labels' own type."""
        best = np.argmax(self._scores(X), axis=1)  # first: unfitted is NotFittedError
        return self.classes_[best]

    def predict_unknown(self, X: Any) -> np.ndarray:
        """True for a row far from every learned class (``docs/model.md``, Unknown objects):
        what a robot asks before it names an object."""
        check_is_fitted(self)
        X = validate_data(self, X, reset=False, **_ARRAY)
        return self.model_.predict({self._domain: X}, return_unknown=True)[1]

    def _scores(self, X: Any) -> np.ndarray:
        check_is_fitted(self)
        X = validate_data(self, X, reset=False, **_ARRAY)
        return self.model_.decision_function({self._domain: X})[:, self._order]

    # -- saving and loading -----------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Write the model's bundle (:meth:`Model.save`); ``Model.load`` reads it as well."""
        check_is_fitted(self)
        return self.model_.save(path)

    @classmethod
    def load(cls, path: str | Path, **options: Any) -> ContinualClassifier:
        """An estimator from a one-domain bundle (``options``: :meth:`Model.load`'s), its
        parameters the bundle's; a bundle another way wrote has string labels and the width
        of its extractor's input."""
        return cls.from_model(Model.load(path, **options))

    @classmethod
    def from_model(cls, model: Model) -> ContinualClassifier:
        """Wrap a fitted one-domain :class:`Model`, which the estimator then learns into."""
        if len(model.domains) != 1:
            raise UsageError(
                f"the estimator is one domain's; this model has {', '.join(model.domains)}: "
                "use clfusion.Model for several domains"
            )
        name, part = next(iter(model.domains.items()))
        est = cls(
            strategy=registry.name_of("strategies", type(model.strategy)),
            params=model.strategy.get_params(),
            modality=part.modality,
            domain=name,
            pretrain=model.pretrain_protocol,
            unknown_quantile=model.unknown_quantile,
        )
        noted = _noted(model.history)
        est.model_ = model
        est.labels_dtype_ = np.dtype(noted.get("labels", "<U1"))
        if "n_features_in" in noted or len(part.input_shape) == 1:  # else: not known, unchecked
            est.n_features_in_ = int(noted.get("n_features_in", part.input_shape[0]))
        est._columns()
        return est

    # -- helpers ----------------------------------------------------------------------------
    @property
    def _domain(self) -> str:
        return self.domain or self.modality

    def _checked(self, X: Any, y: Any, *, reset: bool) -> tuple[np.ndarray, np.ndarray]:
        """``X, y`` checked once, at the edge, by scikit-learn's own rules (its messages)."""
        if isinstance(X, Mapping) and not issparse(X):  # a dok_matrix is a mapping
            raise UsageError("X is one domain's array here; for several domains use clfusion.Model")
        X, y = validate_data(self, X, y, reset=reset, **_ARRAY)
        check_classification_targets(y)
        return X, y

    def _check_kind(self, y: np.ndarray) -> None:
        """Labels of the kind learned so far: an int ``3`` and a str ``"3"`` are one class
        name in the model, so mixing kinds would merge or split classes silently."""
        if y.dtype.kind != self.labels_dtype_.kind and not _both_text(y, self.labels_dtype_):
            raise ValueError(
                f"y's labels are {_kind(y.dtype)} but the classes learned so far are "
                f"{_kind(self.labels_dtype_)}: give labels of one kind"
            )

    def _check_declared(self, y: np.ndarray, classes: Any) -> None:
        """Every label of ``y`` among the ``classes`` a ``partial_fit`` caller declared."""
        if classes is None:
            return
        extra = sorted(set(y.tolist()) - set(np.asarray(classes).tolist()))
        if extra:
            raise ValueError(f"y holds {extra[0]!r}, not one of the declared classes")

    def _columns(self) -> None:
        """``classes_`` (sorted, of the labels' type) and the model's column of each."""
        values = np.array([_parse(n, self.labels_dtype_) for n in self.model_.learned_classes])
        if self.labels_dtype_.kind == "O":
            values = values.astype(object)
        self._order = np.argsort(values, kind="stable")
        self.classes_ = values[self._order]


#: what ``validate_data`` accepts: numbers of any dtype, images and series as well as rows
_ARRAY = {"dtype": "numeric", "allow_nd": True}


def _names(y: np.ndarray) -> list[str]:
    """The model's class names of labels ``y``: ``str`` of each; labels of one dtype kind
    print distinctly, and :func:`_parse` reads them back."""
    return [str(v) for v in y.tolist()]


def _parse(name: str, dtype: np.dtype) -> Any:
    """A class name back to the label it was made from (``str`` of a value of ``dtype``)."""
    if dtype.kind == "b":
        return name == "True"
    if dtype.kind in "iu":
        return int(name)
    if dtype.kind == "f":
        return float(name)
    return name


def _kind(dtype: np.dtype) -> str:
    """A label dtype in words, for an error message."""
    words = {"b": "booleans", "i": "integers", "u": "integers", "f": "floats"}
    return f"{words.get(dtype.kind, 'strings')} ({dtype})"


def _both_text(y: np.ndarray, dtype: np.dtype) -> bool:
    """Strings in a ``str`` array and in an ``object`` array are labels of one kind."""
    return {y.dtype.kind, dtype.kind} <= {"U", "O"}


def _noted(history: list[Any]) -> dict[str, Any]:
    """The estimator's last history entry (empty for a bundle written by ``Model`` itself)."""
    for entry in reversed(history):
        if isinstance(entry, dict) and isinstance(entry.get(HISTORY_KEY), dict):
            return entry[HISTORY_KEY]
    return {}
