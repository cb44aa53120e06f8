"""The fleet's work as pieces of planned paths: what is left, and how to share it out.

Each AUP's plan is a sequence of way-points (main and observation, in flight order) named by the
plan's AUP name. A `Segment` is a run of consecutive way-points of one plan, ``start..end``
inclusive, flown as one sortie. A way-point is *resolved* once the controller reached it (or
gave up on it). What is left of a plan are the runs of unresolved way-points; for coverage each
is begun one way-point early (at the last resolved one) so that the leg into the run, e.g. a line
that was interrupted half way, is flown whole; resolved legs are not flown again. Sampling
way-points are places, not legs: their runs begin at the first unresolved one (a sortie of one
way-point is ``start == end``). Way-points are the plan's, `NorthEast` points as
`gcs.planfile.read.FlyPlan` gives them. All pure functions.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

from gcs.core.frames import NorthEast

__all__ = ["Segment", "cut_at", "length_m", "remaining", "share_out", "sortie_m", "split"]


@dataclass(frozen=True, slots=True, order=True)
class Segment:
    """Way-points ``start..end`` (inclusive, ``end >= start``) of the plan named ``plan``."""

    plan: str
    start: int
    end: int

    def __post_init__(self) -> None:
        if not 0 <= self.start <= self.end:
            raise ValueError(
                f"segment {self.plan}[{self.start}..{self.end}] needs 0 <= start <= end"
            )

    def indices(self) -> range:
        """The way-point indices the segment flies."""
        return range(self.start, self.end + 1)


def remaining(
    plan: str, n_waypoints: int, resolved: Iterable[int], *, lead_in: bool = True
) -> list[Segment]:
    """What is left of a plan of ``n_waypoints`` way-points given the resolved indices; with
    ``lead_in`` (coverage) each run starts at the resolved way-point before it."""
    done = set(resolved)
    out: list[Segment] = []
    i = 0
    while i < n_waypoints:
        if i in done:
            i += 1
            continue
        j = i
        while j + 1 < n_waypoints and j + 1 not in done:
            j += 1
        if not lead_in:
            out.append(Segment(plan, i, j))
        else:
            start = max(i - 1, 0)
            out.append(Segment(plan, start, max(j, min(start + 1, n_waypoints - 1))))
        i = j + 1
    return out


def cut_at(
    segments: Sequence[Segment], sorties: Sequence[tuple[int, int]], *, places: bool
) -> list[Segment]:
    """The segments cut where the plan's sorties (way-points ``first..last``, in order) begin
    and end, so that each piece is flown within one battery. Coverage sorties share the
    way-point where one ends and the next resumes, and a coverage piece needs a leg; a sampling
    piece (``places``) may be one way-point. No sorties: the segments as they are."""
    if not sorties:
        return list(segments)
    out: list[Segment] = []
    for seg in segments:
        for first, last in sorties:
            lo, hi = max(seg.start, first), min(seg.end, last)
            if hi > lo or (places and hi == lo):
                out.append(Segment(seg.plan, lo, hi))
    return out


def length_m(segment: Segment, points_n_e_m: Sequence[NorthEast]) -> float:
    """Path length of a segment along its plan's way-points."""
    return sum(
        math.dist(points_n_e_m[k], points_n_e_m[k + 1]) for k in range(segment.start, segment.end)
    )


def split(
    segment: Segment, parts: int, points_n_e_m: Sequence[NorthEast], kinds: Sequence[str]
) -> list[Segment]:
    """Cut a segment into up to ``parts`` consecutive pieces of about equal length: coverage at
    main way-points (no line cut in the middle), a piece ending where the next begins; sampling
    between ponds (``kinds`` "sample"), each pond in one piece only."""
    places = all(kinds[k] == "sample" for k in segment.indices())
    first = segment.start + 1
    cuts = [k for k in range(first, segment.end + places) if places or kinds[k] == "main"]
    total = length_m(segment, points_n_e_m)
    if parts <= 1 or not cuts or (total <= 0.0 and not places):
        return [segment]
    arc = {segment.start: 0.0}
    acc = 0.0
    for k in range(segment.start, segment.end):
        acc += math.dist(points_n_e_m[k], points_n_e_m[k + 1])
        arc[k + 1] = acc
    bounds = [segment.start]
    if places:  # the dwell dominates: equal numbers of ponds; piece i is bounds[i]..bounds[i+1]-1
        n = segment.end - segment.start + 1
        inner = {segment.start + round(n * p / parts) for p in range(1, parts)}
        bounds = [*sorted(inner | {segment.start}), segment.end + 1]
        return [Segment(segment.plan, a, b - 1) for a, b in itertools.pairwise(bounds) if b > a]
    for p in range(1, parts):
        target = total * p / parts
        best = min(cuts, key=lambda k: (abs(arc[k] - target), k))
        if best > bounds[-1]:
            bounds.append(best)
    bounds.append(segment.end)
    return [Segment(segment.plan, a, b) for a, b in itertools.pairwise(bounds) if b > a]


def sortie_m(segment: Segment, points_n_e_m: Sequence[NorthEast], home_n_e_m: NorthEast) -> float:
    """Flight of a sortie that flies `segment` from and back to ``home_n_e_m``, metres."""
    first, last = points_n_e_m[segment.start], points_n_e_m[segment.end]
    return (
        math.dist(home_n_e_m, first) + length_m(segment, points_n_e_m) + math.dist(last, home_n_e_m)
    )


def share_out(
    pieces: Sequence[Segment],
    loads_m: dict[int, float],
    cost_m: Callable[[int, int], float],
) -> list[tuple[Segment, int]]:
    """Give each piece, costliest first, to the AUP that would be done with it first: the least
    of its load (``loads_m``, keyed by AUP: metres of flight ahead of it) plus its cost of the
    piece (``cost_m(piece index, AUP)``, e.g. `sortie_m` from its home); returns (piece, AUP)
    pairs."""
    if not loads_m:
        return []
    loads = dict(loads_m)
    out: list[tuple[Segment, int]] = []
    for i in sorted(range(len(pieces)), key=lambda i: -min(cost_m(i, k) for k in loads)):
        who = min(loads, key=lambda k: (loads[k] + cost_m(i, k), k))
        loads[who] += cost_m(i, who)
        out.append((pieces[i], who))
    return out
