"""One adapter that runs an Avalanche strategy as a clfusion strategy (the ``av-*`` baselines).

The field's continual-learning baselines (Replay, EWC, LwF, iCaRL, GDumb, A-GEM, DER, Streaming
LDA, NCM, FeCAM) are Avalanche 0.6's own strategy classes, trained by Avalanche's own training
loop; this module only hands them what clfusion's stream hands every strategy. Each thin module
``strategies/av_<name>.py`` is a declaration: the Avalanche class to build, its own parameters
(:class:`Param`: default, constraint, Avalanche's keyword) and the plugin it reads, if any
(:class:`AvalancheStrategy`); Avalanche (the extra ``clfusion[avalanche]``) is imported when one
of them first learns, never when clfusion starts or ``clfusion list`` runs.

What each one learns from, as fecam and naive do: per domain, the frozen extractor's features
(the last ``layers`` blocks). Each domain has its own learner (its features have their own
width): an Avalanche template over a network like naive's, ``Linear(d, hidden) - ReLU -
Linear(hidden, hidden) - ReLU - Linear(hidden, outputs)``. The head has a fixed width
``outputs`` (default 100 classes, more than any built-in benchmark has): the stream's class
count is not handed to a strategy, and DER and iCaRL need a head whose width never changes.
Prediction scores only the classes the domain has learned (``-inf`` elsewhere, as every
strategy), so the unused outputs never win.

An experience's rows are buffered by :meth:`partial_fit` and learned at the end of the
experience (:meth:`finalise`): they become one Avalanche experience
(:func:`clfusion.interop.avalanche.experience_of`) and the template's ``train`` runs on it, with
its plugins (buffers, regularisers, distillation) doing what they do between experiences.

Seeds: Avalanche draws from the global generators of ``random``, numpy and torch (weights,
shuffling, buffer sampling). Every draw of a learner happens inside :func:`_seeded`, which
seeds the three from the strategy's ``seed``, the domain and the experience count, and restores
their state afterwards, so a run is reproducible and leaves the caller's generators as they
were. Training runs on one torch thread (the tiny matrices gain nothing from more).

Saving: the learned state is each domain's network (its ``state_dict``, the prototypes of NCM,
FeCAM and iCaRL included) and the classes learned, enough to predict after loading. Avalanche's
plugin state between experiences (a replay buffer, EWC's importances, LwF's previous model) is
not saved, so a loaded model predicts but a run cannot ``--resume`` half-way through the stream
(refused with one line rather than continued with lost buffers).
"""

from __future__ import annotations

import inspect
import random
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from operator import attrgetter
from typing import Any, ClassVar

import numpy as np

from clfusion.core.device import current_device
from clfusion.core.errors import DataError, UsageError
from clfusion.core.params import (
    LAYERS,
    OPTIONAL_SEED,
    POSITIVE,
    POSITIVE_INT,
    Constraint,
    Interval,
)
from clfusion.core.strategy import (
    Strategy,
    check_features,
    check_labels,
    class_scores,
    flatten_state,
    parse_state,
)

#: the pip extra that installs Avalanche (``clfusion list`` names it where it is missing)
EXTRA = "avalanche"
OUTPUTS = Interval(int, 2, None)
CLASSES_KEY = "classes"
DIM_KEY = "dim"


@contextmanager
def _seeded(seed: int) -> Iterator[None]:
    """Seed ``random``, numpy and torch with ``seed`` for the duration, one torch thread, and
    put every generator and the thread count back afterwards (see the module docstring)."""
    import torch

    py, npy, threads = random.getstate(), np.random.get_state(), torch.get_num_threads()
    with torch.random.fork_rng(devices=[]):
        random.seed(seed)
        np.random.seed(seed % 2**32)
        torch.manual_seed(seed)
        torch.set_num_threads(1)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # Avalanche's notes about loggers and buffers
                yield
        finally:
            random.setstate(py)
            np.random.set_state(npy)
            torch.set_num_threads(threads)


def body(dim: int, hidden: int) -> Any:
    """The feature network of naive's head: ``Linear(d, h) - ReLU - Linear(h, h) - ReLU``."""
    from torch import nn

    return nn.Sequential(nn.Linear(dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU())


def quiet_evaluator() -> Any:
    """An Avalanche evaluator with no metric and no logger: clfusion measures, not Avalanche."""
    from avalanche.training.plugins import EvaluationPlugin

    return EvaluationPlugin(loggers=[])


class Learner:
    """One domain's Avalanche template, its network and the classes of its experiences."""

    def __init__(self, template: Any, dim: int) -> None:
        self.template = template
        self.dim = dim
        self.history: list[list[int]] = []

    @property
    def model(self) -> Any:
        """The template's network now (GDumb replaces it by a fresh copy every experience)."""
        return self.template.model

    @property
    def seen(self) -> int:
        """Classes learned so far, this experience's included."""
        return len(self.classes)

    @property
    def classes(self) -> list[int]:
        return sorted({c for classes in self.history for c in classes})


@dataclass(frozen=True)
class Param:
    """One declared parameter of an ``av-*`` strategy: its default, what it accepts (checked
    before ``__init__`` runs, as every strategy's) and the keyword Avalanche takes it under
    (``None``: its own name)."""

    default: Any
    accepts: Constraint
    keyword: str | None = None


@dataclass(frozen=True)
class Flag:
    """A constraint: ``True`` or ``False`` (never 0 or 1)."""

    def accepts(self, value: Any) -> bool:
        return isinstance(value, bool)

    def phrase(self) -> str:
        return "must be true or false"


#: the parameters of every ``av-*`` strategy that trains a network, in ``__init__``'s order
NETWORK: dict[str, Param] = {
    "layers": Param(1, LAYERS),
    "hidden": Param(256, POSITIVE_INT),
    "epochs": Param(100, POSITIVE_INT),  # tools/avalanche_epochs.py (perf/avalanche-epochs.json)
    "lr": Param(1e-3, POSITIVE),
    "minibatch": Param(32, POSITIVE_INT),
    "seed": Param(None, OPTIONAL_SEED),
    "outputs": Param(100, OUTPUTS),
}


def _init_taking(declared: dict[str, Param]) -> Any:
    """An ``__init__`` whose signature is ``declared`` (names, order, defaults): it stores each
    parameter under its name and starts with nothing learned. The core reads a strategy's
    parameters from that signature, as scikit-learn does, so it is a real one."""
    signature = inspect.Signature(
        [inspect.Parameter("self", inspect.Parameter.POSITIONAL_OR_KEYWORD)]
        + [
            inspect.Parameter(name, inspect.Parameter.POSITIONAL_OR_KEYWORD, default=p.default)
            for name, p in declared.items()
        ]
    )

    def __init__(self: AvalancheStrategy, *args: Any, **kwargs: Any) -> None:
        bound = signature.bind(self, *args, **kwargs)
        bound.apply_defaults()
        for name in declared:
            setattr(self, name, bound.arguments[name])
        self.pending_: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
        self.learners_: dict[str, Learner] = {}
        self.loaded_: dict[str, list[int]] = {}

    __init__.__signature__ = signature  # type: ignore[attr-defined]
    return __init__


class AvalancheStrategy(Strategy):
    """An Avalanche strategy on one domain's frozen features (see the module docstring).

    Parameters shared by every ``av-*`` strategy:
        layers: extractor blocks that form the feature.
        hidden: width of the two hidden layers of the network.
        epochs: Avalanche's ``train_epochs`` per experience. 100 by default: Avalanche's 10
            left the audio network at 83% on its own first experience; from 50 every network
            reaches 100% on every built-in domain's first experience, and 100 is twice that
            (tools/avalanche_epochs.py, perf/avalanche-epochs.json).
        lr: Adam's learning rate.
        minibatch: Avalanche's ``train_mb_size``.
        seed: the seed rule's seed (``None``: the stream seed).
        outputs: the head's fixed width (the largest class index + 1 it can learn).

    A subclass is a declaration: :attr:`template` (the Avalanche class), :attr:`params` (its
    own parameters after the shared ones) and, where it reads an Avalanche plugin's state,
    :attr:`plugin_name`; the class builds its ``__init__`` and constraints from them. Only a
    strategy that Avalanche builds another way (iCaRL, Streaming LDA) overrides :meth:`build`.
    """

    #: the Avalanche strategy class of ``avalanche.training`` that :meth:`build` builds
    template: ClassVar[str] = ""
    #: the parameters every strategy of this kind takes (:data:`NETWORK` here)
    shared: ClassVar[dict[str, Param]] = NETWORK
    #: the strategy's own parameters, after the shared ones, handed to Avalanche by keyword
    params: ClassVar[dict[str, Param]] = {}
    #: the class name of the Avalanche plugin the strategy reads (a buffer, EWC's importances)
    plugin_name: ClassVar[str] = ""
    #: attributes of that plugin whose tensors it keeps between experiences (memory_bytes)
    plugin_state: ClassVar[tuple[str, ...]] = ()
    #: whether it keeps rows of earlier experiences (a rehearsal buffer)
    rehearsal: ClassVar[bool] = False
    #: whether it trains its network by gradient descent (NCM, FeCAM, SLDA do not)
    trains_network: ClassVar[bool] = True
    relative_cost = 6
    #: the module it needs and the pip extra that installs it (``clfusion list`` says so where
    #: it is missing, as for a logger)
    needs: ClassVar[str] = "avalanche"
    extra: ClassVar[str] = EXTRA

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        declared = {**cls.shared, **cls.params}
        cls.parameter_constraints = {name: p.accepts for name, p in declared.items()}
        if "__init__" not in vars(cls):
            cls.__init__ = _init_taking(declared)  # type: ignore[method-assign]

    # -- what a subclass says ---------------------------------------------------------------
    def keywords(self) -> dict[str, Any]:
        """The strategy's own parameters under Avalanche's keywords."""
        return {p.keyword or name: getattr(self, name) for name, p in self.params.items()}

    def build(self, dim: int) -> Any:
        """The Avalanche strategy (a template) for a domain of ``dim`` features (called once
        per domain, seeded): :attr:`template` over naive's network, given :meth:`keywords`
        and :meth:`common`; :meth:`scores` calls its ``model``."""
        import avalanche.training

        model, optimizer, criterion = self.network(dim)
        template = getattr(avalanche.training, self.template)
        return template(
            model=model,
            optimizer=optimizer,
            criterion=criterion,
            **self.keywords(),
            **self.common(),
        )

    def plugin(self, learner: Learner) -> Any:
        """The domain's template's plugin named :attr:`plugin_name` (the template itself where
        none is named: DER keeps its buffer there)."""
        if not self.plugin_name:
            return learner.template
        return next(p for p in learner.template.plugins if type(p).__name__ == self.plugin_name)

    def common(self) -> dict[str, Any]:
        """The keyword arguments every Avalanche template takes, from the shared parameters."""
        return {
            "train_mb_size": self.minibatch,
            "train_epochs": self.epochs,
            "eval_mb_size": 256,
            "device": current_device(),
            "evaluator": quiet_evaluator,
        }

    def network(self, dim: int) -> tuple[Any, Any, Any]:
        """``(model, optimizer, criterion)``: naive's network over ``dim`` features, Adam."""
        import torch
        from torch import nn

        model = nn.Sequential(body(dim, self.hidden), nn.Linear(self.hidden, self.outputs))
        return model, torch.optim.Adam(model.parameters(), lr=self.lr), nn.CrossEntropyLoss()

    def before_train(self, learner: Learner) -> None:
        """Called before each experience is trained (a buffer sized per class grows here)."""
        return None

    def scores(self, learner: Learner, X: Any) -> Any:
        """The network's class scores ``(n, outputs or more)`` of the feature rows ``X``."""
        learner.model.eval()
        return learner.model(X.to(current_device()))

    def buffer_rows(self) -> int | None:
        """Rows of earlier experiences held, summed over the domains (``None``: none kept)."""
        return None

    # -- learning ---------------------------------------------------------------------------
    def _seed_for(self, domain: str, step: int) -> int:
        """The draws of ``domain``'s ``step``-th training: from the seed, the domain's
        position among the domains learned, and the step (never Python's salted hash)."""
        position = (
            list(self.learners_).index(domain) if domain in self.learners_ else len(self.learners_)
        )
        return int(np.random.SeedSequence([self.seed or 0, position, step]).generate_state(1)[0])

    def partial_fit(self, X: Any, y: Any, domain: str) -> AvalancheStrategy:
        dim = self.learners_[domain].dim if domain in self.learners_ else None
        if dim is None and self.pending_.get(domain):
            dim = self.pending_[domain][0][0].shape[1]
        X = check_features(X, n_features=dim)
        y = check_labels(y, X.shape[0])
        if y.min() < 0 or y.max() >= self.outputs:
            raise DataError(
                f"{self.name} learns class indices 0..{self.outputs - 1} (parameter outputs), "
                f"got {int(y.min())}..{int(y.max())}"
            )
        self.pending_.setdefault(domain, []).append((X.astype(np.float32), y))
        return self

    def finalise(self) -> None:
        """Train each domain's pending rows as one Avalanche experience."""
        from clfusion.interop.avalanche import experience_of, require_avalanche

        for domain in [d for d, parts in self.pending_.items() if parts]:
            X = np.concatenate([p[0] for p in self.pending_[domain]])
            y = np.concatenate([p[1] for p in self.pending_[domain]])
            if domain not in self.learners_:
                require_avalanche()
                with _seeded(self._seed_for(domain, 0)):
                    template = self.build(X.shape[1])
                self.learners_[domain] = Learner(template, X.shape[1])
            learner = self.learners_[domain]
            learner.history.append(sorted(int(c) for c in np.unique(y)))
            step = len(learner.history)
            exp = experience_of(X, y, index=step - 1, history=learner.history, outputs=self.outputs)
            with _seeded(self._seed_for(domain, step)):
                self.before_train(learner)
                learner.template.train(exp)
            self.pending_[domain] = []

    @property
    def finalised(self) -> bool:
        return not any(self.pending_.values())

    # -- prediction -------------------------------------------------------------------------
    def _domain_classes(self, domain: str) -> list[int]:
        if domain in self.learners_:
            return self.learners_[domain].classes
        return self.loaded_.get(domain, [])

    @property
    def classes_(self) -> np.ndarray:
        found = {c for d in [*self.learners_, *self.loaded_] for c in self._domain_classes(d)}
        return np.array(sorted(found), dtype=np.int64)

    def decision_function(self, X: Any, domain: str) -> np.ndarray:
        import torch

        self.check_finalised("predicting")
        if domain not in self.learners_:
            raise UsageError(f"strategy {self.name!r} has not learned domain {domain!r}")
        learner = self.learners_[domain]
        X = check_features(X, n_features=learner.dim)
        classes = learner.classes
        try:
            with torch.no_grad(), _seeded(0):
                out = self.scores(learner, torch.as_tensor(X, dtype=torch.float32))
        except torch.linalg.LinAlgError as exc:  # Avalanche's FeCAM on a negative feature
            raise DataError(
                f"{self.name} cannot score domain {domain!r}: Avalanche's pseudo-inverse failed "
                f"({str(exc).splitlines()[0]}); its Tukey transform x ** beta is NaN on a "
                "negative feature, and so is every covariance it enters"
            ) from None
        values = out.detach().cpu().numpy().astype(np.float64)[:, classes]
        # a distance Avalanche could not compute (FeCAM's Tukey of a negative feature) is NaN;
        # it scores as a class that cannot be predicted, never as an arbitrary winner
        values[~np.isfinite(values)] = -np.inf
        return class_scores(values, classes, self.classes_)

    # -- state ------------------------------------------------------------------------------
    def rehearsal_rows(self) -> int | None:
        return self.buffer_rows() if self.rehearsal else None

    def state_arrays(self) -> dict[str, np.ndarray]:
        domains = {}
        for domain, learner in self.learners_.items():
            arrays = {
                f"net.{k}": v.detach().cpu().numpy()
                for k, v in learner.model.state_dict().items()
                if v is not None
            }
            arrays.update(self.extra_state(learner))
            arrays[CLASSES_KEY] = np.array(learner.classes, dtype=np.int64)
            arrays[DIM_KEY] = np.array([learner.dim], dtype=np.int64)
            domains[domain] = arrays
        return flatten_state(domains)

    def load_state_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        """Each domain's network back, for prediction (the module docstring says what is not
        saved)."""
        import torch

        from clfusion.interop.avalanche import require_avalanche

        require_avalanche()
        domains, _ = parse_state(arrays)
        for i, (domain, fields) in enumerate(domains.items()):
            dim = int(fields[DIM_KEY][0])
            with _seeded(i):
                template = self.build(dim)
            state = {
                k[4:]: torch.from_numpy(np.array(v)) for k, v in fields.items() if k[:4] == "net."
            }
            learner = Learner(template, dim)
            learner.history = [[int(c) for c in fields[CLASSES_KEY]]]
            self.restore_model(template.model, state, learner.classes)
            self.load_extra_state(learner, fields)
            self.learners_[domain] = learner

    def restore_model(self, model: Any, state: dict[str, Any], classes: list[int]) -> None:
        """Load ``state`` into a freshly built ``model``. Avalanche's NCM and FeCAM
        classifiers score from class dictionaries that their saved tensors are stacked from
        (row ``c`` is class ``c``): they are rebuilt for the ``classes`` learned."""
        for name, value in state.items():  # buffers that start as None take their saved size
            owner, _, leaf = name.rpartition(".")
            module = model.get_submodule(owner) if owner else model
            if leaf in module._buffers and module._buffers[leaf] is None:
                module._buffers[leaf] = value.clone()
        model.load_state_dict(state, strict=False)
        for module in model.modules():
            if getattr(module, "class_means", None) is not None and hasattr(
                module, "class_means_dict"
            ):
                module.replace_class_means_dict({c: module.class_means[c] for c in classes})
            if getattr(module, "class_covs", None) is not None:
                module.replace_class_cov_dict({c: module.class_covs[c] for c in classes})

    def extra_state(self, learner: Learner) -> dict[str, np.ndarray]:
        """Learned arrays a template keeps outside its network (Streaming LDA's)."""
        return {}

    def load_extra_state(self, learner: Learner, fields: dict[str, np.ndarray]) -> None:
        """Restore what :meth:`extra_state` returned."""
        return None

    def resume_state(self) -> dict[str, Any]:
        return {"avalanche_plugins_saved": False}

    def restore_resume_state(self, state: dict[str, Any]) -> None:
        raise UsageError(
            f"strategy {self.name!r} cannot resume half-way through a stream: Avalanche's "
            "plugin state (buffers, importances) is not checkpointed; rerun without --resume"
        )

    def memory_bytes(self) -> int:
        """Bytes held between experiences: every domain's network (parameters and buffers,
        prototypes included), plus what :meth:`extra_bytes` says the plugins keep."""
        total = 0
        for learner in self.learners_.values():
            total += sum(v.numel() * v.element_size() for v in learner.model.state_dict().values())
            total += self.extra_bytes(learner)
        return int(total)

    def extra_bytes(self, learner: Learner) -> int:
        """Bytes an Avalanche plugin keeps beyond the network (a buffer's rows, EWC's
        importances, LwF's previous network): by default the tensors of :attr:`plugin_state`
        (none where it names nothing)."""
        if not self.plugin_state:
            return 0
        plugin = self.plugin(learner)
        return tensor_bytes([attrgetter(a)(plugin) for a in self.plugin_state])


class StatisticsStrategy(AvalancheStrategy):
    """An Avalanche classifier that trains no network: class statistics of the frozen
    features themselves (NCM, FeCAM, Streaming LDA), one pass per experience, no random
    draw (so no seed), rehearsal-free. The shared network parameters do not apply; ``outputs``
    is the largest class index + 1 it can learn."""

    trains_network = False
    shared: ClassVar[dict[str, Param]] = {k: NETWORK[k] for k in ("layers", "outputs")}
    #: Avalanche's classifier (``avalanche.models``) given :meth:`keywords`, and the plugin
    #: (``avalanche.training.plugins``) that updates its statistics (NCM's, FeCAM's)
    classifier: ClassVar[str] = ""
    update: ClassVar[str] = ""

    def build(self, dim: int) -> Any:
        from avalanche import models
        from avalanche.training import plugins

        classifier = getattr(models, self.classifier)(**self.keywords())
        return self.prototype_template(dim, classifier, getattr(plugins, self.update)())

    def common(self) -> dict[str, Any]:
        return {
            "train_mb_size": 256,
            "train_epochs": 1,
            "eval_mb_size": 256,
            "device": current_device(),
            "evaluator": quiet_evaluator,
        }

    def prototype_template(self, dim: int, classifier: Any, plugin: Any) -> Any:
        """Avalanche's ``Naive`` over the identity feature extractor with ``classifier``
        (NCM or FeCAM) at evaluation, its statistics updated from each experience's rows by
        ``plugin``; nothing is trained (zero epochs, the train head never used)."""
        from avalanche.models import TrainEvalModel
        from avalanche.training import Naive
        from torch import nn
        from torch.optim import SGD

        model = TrainEvalModel(
            feature_extractor=nn.Identity(),
            train_classifier=nn.Linear(dim, self.outputs),
            eval_classifier=classifier,
        )
        return Naive(
            model=model,
            optimizer=SGD(model.parameters(), lr=0.0),
            criterion=nn.CrossEntropyLoss(),
            plugins=[plugin],
            **{**self.common(), "train_epochs": 0},
        )


class RehearsalStrategy(AvalancheStrategy):
    """An Avalanche strategy with a rehearsal buffer of ``per_class`` rows per class seen.

    Avalanche sizes its buffers in rows in total; before each experience the total is set to
    ``per_class`` times the classes seen so far (this experience's included), through
    :meth:`resize`, so the buffer keeps ``per_class`` rows of every class as the stream grows
    (Avalanche's own policy decides which rows, and how it splits them)."""

    rehearsal = True
    shared: ClassVar[dict[str, Param]] = {**NETWORK, "per_class": Param(20, POSITIVE_INT)}
    #: the keyword Avalanche takes ``per_class`` under
    buffer_keyword: ClassVar[str] = "mem_size"

    def keywords(self) -> dict[str, Any]:
        return {self.buffer_keyword: self.per_class, **super().keywords()}

    def resize(self, learner: Learner) -> None:
        """Set the buffer size from ``per_class`` and the classes seen: by default a plugin
        with a storage policy (Replay's and GDumb's), whose total is ``mem_size``."""
        plugin = self.plugin(learner)
        plugin.mem_size = plugin.storage_policy.max_size = self.per_class * learner.seen

    def rows(self, learner: Learner) -> int:
        """Rows the domain's buffer holds now (by default its storage policy's buffer)."""
        return len(self.plugin(learner).storage_policy.buffer)

    def before_train(self, learner: Learner) -> None:
        self.resize(learner)

    def buffer_rows(self) -> int | None:
        return int(sum(self.rows(learner) for learner in self.learners_.values()))

    def extra_bytes(self, learner: Learner) -> int:
        """The buffer's rows: float32 features and an int64 label each."""
        return self.rows(learner) * (4 * learner.dim + 8)


def tensor_bytes(obj: Any, seen: set[int] | None = None) -> int:
    """Bytes of every tensor reachable from ``obj`` through attributes, dicts, lists and
    tuples (each tensor counted once): what a plugin or buffer holds."""
    import torch

    seen = set() if seen is None else seen
    if id(obj) in seen:
        return 0
    seen.add(id(obj))
    if isinstance(obj, torch.Tensor):
        return obj.numel() * obj.element_size()
    if isinstance(obj, torch.nn.Module):
        return sum(tensor_bytes(v, seen) for v in obj.state_dict(keep_vars=True).values())
    if isinstance(obj, dict):
        return sum(tensor_bytes(v, seen) for v in obj.values())
    if isinstance(obj, (list, tuple)):
        return sum(tensor_bytes(v, seen) for v in obj)
    if hasattr(obj, "__dict__") and type(obj).__module__.startswith("avalanche"):
        return sum(tensor_bytes(v, seen) for v in vars(obj).values())
    return 0


def dataset_rows(dataset: Any) -> int:
    """Rows of an Avalanche buffer's dataset (0 when there is none yet)."""
    return 0 if dataset is None else len(dataset)
