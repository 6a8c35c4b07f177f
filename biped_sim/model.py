"""The immutable model object: validated configuration, zero-pose body, trees per root."""

from __future__ import annotations

from dataclasses import dataclass, field

from .body import BodyModel, build_body
from .config import ModelConfig, load_model
from .tree import KinematicTree, Root, build_tree


@dataclass(frozen=True, eq=False)
class Model:
    """Everything that is fixed during a run.  Trees are built once per root and cached."""
    config: ModelConfig
    body: BodyModel
    _trees: dict = field(default_factory=dict, repr=False)

    def tree(self, root: Root | None = None, *, side: str | None = None, pivot: str = "toe") -> KinematicTree:
        """The tree rooted at ``root`` (or at ``side``'s foot pivoting at ``pivot``)."""
        if root is None:
            root = Root(side=side or self.config.support_side, pivot=pivot)
        t = self._trees.get(root)
        if t is None:
            t = build_tree(self.body, root, kf1=self.config.slip_damping_kf1)
            self._trees[root] = t
        return t


def model_from_config(cfg: ModelConfig) -> Model:
    return Model(config=cfg, body=build_body(cfg))


def load(path=None) -> Model:
    """Load ``config/model.yaml`` (or ``path``) into a :class:`Model`."""
    return model_from_config(load_model(path))
