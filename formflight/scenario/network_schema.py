"""The schema of a scenario file's ``[network]`` table: loss (Bernoulli or
Gilbert-Elliott), delay, send rate, hold, per-link overrides, dropouts, event triggers and
switching graphs, with the bounds that keep them computable."""

from __future__ import annotations

from typing import Literal

from pydantic import ConfigDict, Field, SkipValidation

from .shape_schema import STRICT
from .shape_schema import StrictModel as _Model

#: Longest message delay (s), and most per-link overrides, dropouts, switching graphs.
MAX_DELAY = 1e4
MAX_LINKS = 100_000
MAX_GRAPHS = 1000


class GilbertElliottModel(_Model):
    """Bursty loss: a good and a bad state, each with its loss probability."""

    model: Literal["gilbert-elliott"] = Field(description="gilbert-elliott")
    good: float = Field(0.0, ge=0, le=1, description="loss probability in the good state")
    bad: float = Field(1.0, ge=0, le=1, description="loss probability in the bad state")
    to_bad: float = Field(gt=0, description="rate of good -> bad transitions, 1/s (> 0)")
    to_good: float = Field(gt=0, description="rate of bad -> good transitions, 1/s (> 0)")


class DelayTableModel(_Model):
    """Per-message delay: ``base`` plus random jitter."""

    base: float = Field(0.0, ge=0, le=MAX_DELAY, description="constant part, s (>= 0)")
    jitter: float = Field(
        0.0, ge=0, le=MAX_DELAY, description="uniform: width; exponential: mean, s (>= 0)"
    )
    distribution: Literal["constant", "uniform", "exponential"] = Field(
        "uniform", description="of the jitter: uniform on [0, jitter] or exponential"
    )
    max: float | None = Field(
        None, gt=0, le=MAX_DELAY, description="exponential: longest delay, s (later = lost)"
    )


LossField = float | GilbertElliottModel
DelayField = float | DelayTableModel
_LOSS_DOC = "probability per message (Bernoulli, 0..1) or a gilbert-elliott table"
_DELAY_DOC = "s per message: a number (constant) or a table with base and jitter"


class LinkOverrideModel(_Model):
    """Loss and delay of one link ``from -> to`` (0: the leader's broadcast)."""

    model_config = ConfigDict(**STRICT, populate_by_name=True)
    from_: int = Field(alias="from", ge=0, description="sender (0: the leader)")
    to: int = Field(ge=1, description="receiver (a drone)")
    loss: SkipValidation[LossField] | None = Field(None, description=_LOSS_DOC)
    delay: SkipValidation[DelayField] | None = Field(None, description=_DELAY_DOC)


class DropoutModel(_Model):
    """A node silent from ``start`` to ``end``; with ``to``, only its link to that drone."""

    node: int = Field(ge=0, description="the drone (1..N), or 0: the leader's broadcast")
    start: float = Field(ge=0, description="s (>= 0)")
    end: float = Field(description="s (> start)")
    to: int | None = Field(
        None,
        ge=1,
        description="the receiver: only the link node -> to (an edge of the graph or of a "
        "switching graph) is silent (default: every link of node)",
    )


class TriggerModel(_Model):
    """Event-triggered sending with a heartbeat."""

    alpha: float = Field(ge=0, description="send when alpha_i moved more (max-norm) ...")
    p_hat: float = Field(ge=0, description="... or p_hat_i moved more, m ...")
    heartbeat: float = Field(gt=0, description="... or this long since the last message, s")


class SwitchingModel(_Model):
    """The graph changes over time: a schedule, or random switching with a dwell time."""

    kind: Literal["schedule", "random"] = Field(description="schedule or random")
    graphs: SkipValidation[list[list[tuple[int, int] | tuple[int, int, float]]]] = Field(
        description="edge sets, each as graph.edges ([from, to] or [from, to, weight])"
    )
    times: list[float] | None = Field(
        None, description="schedule: increasing start times, s (>= 0)"
    )
    order: list[int] | None = Field(
        None, description="schedule: the graph (0-based) from each time (default 0, 1, ...)"
    )
    dwell: float | None = Field(None, gt=0, description="random: time on each graph, s")
    seed: int | None = Field(
        None, ge=0, le=2**63 - 1, description="random: seed (default network.seed)"
    )
    window: float | None = Field(
        None, gt=0, description="check: the union over each window needs a spanning tree, s"
    )


class NetworkFileModel(_Model):
    """Unreliable links (sampled mode): loss, delay, send rate, switching, dropouts."""

    seed: int = Field(0, ge=0, le=2**63 - 1, description="seed of every link's stream")
    loss: SkipValidation[LossField] = Field(0.0, description=_LOSS_DOC)
    delay: SkipValidation[DelayField] = Field(0.0, description=_DELAY_DOC)
    rate_hz: float | None = Field(
        None, gt=0, description="send rate, Hz (default and most: the controller rate)"
    )
    hold: Literal["hold", "extrapolate"] = Field(
        "hold", description="between messages: hold the last value, or extrapolate p_hat"
    )
    links: list[LinkOverrideModel] | None = Field(
        None, max_length=MAX_LINKS, description="per-link loss and delay"
    )
    dropouts: list[DropoutModel] | None = Field(
        None, max_length=MAX_LINKS, description="nodes, or single links, silent for a while"
    )
    trigger: TriggerModel | None = Field(None, description="event-triggered sending")
    switching: SwitchingModel | None = Field(None, description="the graph over time")
