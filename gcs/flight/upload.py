"""Upload missions to many vehicles at once, each verified by reading it back.

Contract
--------
A plan's missions come from `gcs.planfile.read.load_plan` as `VehicleJob`s (one per AUP: its
sysid, name, plan flavour and `MissionItem`s); a plan with any defect is refused there, before
anything is sent.

`upload_and_verify(link, job)` does, for one vehicle, and always in this order: wait for its
HEARTBEAT (discovery), decide the flavour (`flavour` override, else HEARTBEAT.autopilot, else
PX4's standard protocol), refuse a plan of the other flavour (an ArduPilot mission's seq 0 is the
home slot, a PX4 one's is the take-off: sending one as the other would fly a different route, so
it is refused, not converted), upload (`gcs.mavlink.protocol.Upload`), then download (`Download`,
sharing the round-trip estimate), each item checked as it arrives (`ReadBack`, the check of
`compare_items`). `UploadReport.verified` is True only when the
vehicle ACCEPTED the upload and the read-back matches item for item. When an upload fails on an
ArduPilot vehicle (not atomic: it may now hold a mix of old and new items), the mission is read
back anyway and the report says what the vehicle holds. Nothing here ever arms the vehicle,
changes its mode or starts the mission. Every exit path returns a report; only cancellation of
the calling task propagates (after telling the vehicle OPERATION_CANCELLED).

`upload_fleet` runs `upload_and_verify` for every job concurrently on one link. `download` reads
one vehicle's mission. `timeout_s` bounds the whole operation per vehicle.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from gcs.link.endpoint import MavlinkLink, VehicleInfo
from gcs.mavlink.items import MissionItem
from gcs.mavlink.protocol import (
    MISSION,
    Download,
    MissionValidationError,
    Outcome,
    ReadBack,
    RttEstimator,
    TimeoutPolicy,
    TransferResult,
    Upload,
    compare_items,
)
from gcs.planfile.read import VehicleJob

log = logging.getLogger(__name__)

DEFAULT_TIMEOUT_S = 120.0
DISCOVERY_TIMEOUT_S = 10.0
#: Progress callback: (sysid, stage, fraction 0..1). Stages: discover, upload, verify, done.
Progress = Callable[[int, str, float], None]

# Per-step retries. The devguide's 5 is a bound for a GCS's own timeouts; here a step also
# counts every re-request of the same item by the vehicle, and at 20 % loss each way a step
# fails 36 % of the time: six failures in a row happen once in ~460 steps, i.e. most
# 500-item transfers. The vehicle keeps re-requesting for 5 s (PX4) / 8 s (ArduPilot), so
# waiting longer than MAVSDK costs nothing on a good link and saves the transfer on a bad one.
# The backoff stops at 0.5 s: a vehicle drops a download after 5 s without a request, and with
# 1.5 s steps a few lost requests in a row were enough for that at 20 % loss (seen in CI).
LOSSY_LINK_POLICY = TimeoutPolicy(max_retries=12, max_timeout_s=0.5)
# An ArduCopter just booted may refuse an upload with NO_SPACE before its storage is ready
# ("for a few seconds", its SITL's notes): NO_SPACE is asked again once a second for this long
# (vehicle time) before it counts as the mission being too large.
NO_SPACE_RETRY_S = 5.0


@dataclass(frozen=True, slots=True)
class UploadReport:
    """How one vehicle's upload ended.

    ok: uploaded, read back and matching (then `verified` is True). stage: where it ended
    (discover, flavour, upload, verify, done). retries: re-sent messages of upload plus
    read-back. differences: the read-back's mismatches (at most the first 20 lines).
    seconds: how long it took on the link's clock (vehicle seconds: against a simulator run
    with --speedup K, K times the wall seconds); time_scale: that K (`wall_s`).
    """

    sysid: int
    name: str
    items: int
    seconds: float
    retries: int
    verified: bool
    stage: str
    flavour: str | None = None
    error: str | None = None
    differences: tuple[str, ...] = ()
    vehicle_items: int | None = None
    time_scale: float = 1.0

    @property
    def wall_s(self) -> float:
        """How long it took in wall seconds."""
        return self.seconds / self.time_scale

    @property
    def ok(self) -> bool:
        """True when the mission is on the vehicle and verified."""
        return self.verified and self.error is None

    def to_json(self) -> dict[str, Any]:
        """The report as a JSON object (``haucs upload --json``)."""
        return {
            "sysid": self.sysid,
            "name": self.name,
            "items": self.items,
            "seconds": round(self.wall_s, 3),  # wall
            "vehicle_seconds": round(self.seconds, 3),  # the link's clock (--speedup)
            "retries": self.retries,
            "verified": self.verified,
            "flavour": self.flavour,
            "stage": self.stage,
            "error": self.error,
            "vehicle_items": self.vehicle_items,
            "differences": list(self.differences),
        }


@dataclass(frozen=True, slots=True)
class DownloadReport:
    """A downloaded mission: items (seq order), flavour, and home (lat, lon degE7) if known."""

    sysid: int
    compid: int
    flavour: str | None
    items: tuple[MissionItem, ...]
    seconds: float
    retries: int
    home_e7: tuple[int, int] | None = None


# ---- one vehicle -----------------------------------------------------------------------------


@dataclass(slots=True)
class _Clock:
    start_s: float
    clock: Callable[[], float] = time.monotonic
    retries: int = 0
    extra: dict[str, Any] = field(default_factory=dict)

    def elapsed_s(self) -> float:
        return self.clock() - self.start_s

    def remaining_s(self, timeout_s: float) -> float:
        return max(0.0, timeout_s - self.elapsed_s())


def _vehicle_flavour(info: VehicleInfo, override: str | None) -> str:
    if override is not None:
        return override
    if info.flavour is None:
        log.warning(
            "vehicle %d: autopilot %d is neither PX4 nor ArduPilot; using the standard "
            "(PX4) mission protocol",
            info.sysid,
            info.autopilot,
        )
        return "px4"
    return info.flavour


def _flavour_problem(job: VehicleJob, flavour: str, detected: str | None) -> str | None:
    if job.plan_flavour is None or job.plan_flavour == flavour:
        return None
    how = "detected from its HEARTBEAT" if detected == flavour else "as given with --flavour"
    return (
        f"{job.name} was planned for {job.plan_flavour} but vehicle {job.sysid} is "
        f"{flavour} ({how}); the missions differ (ArduPilot keeps home at seq 0), so it "
        f"was not sent: re-plan with haucs plan --flavour {flavour}"
    )


async def _download(
    link: MavlinkLink,
    info: VehicleInfo,
    policy: TimeoutPolicy,
    rtt: RttEstimator,
    timeout_s: float,
    on_progress: Callable[[float], None] | None = None,
    check: ReadBack | None = None,
) -> TransferResult:
    download = Download(
        info.sysid,
        info.compid,
        MISSION,
        link.send_to(info.sysid),
        policy,
        rtt=rtt,
        source_system=link.settings.sysid,
        source_component=link.settings.compid,
    )
    if check is not None:
        download.on_item = check.add  # each item checked while the vehicle sends the next
    return await link.run_transfer(download, timeout_s=timeout_s, on_progress=on_progress)


async def upload_and_verify(
    link: MavlinkLink,
    job: VehicleJob,
    *,
    flavour: str | None = None,
    timeout_s: float = DEFAULT_TIMEOUT_S,
    policy: TimeoutPolicy = LOSSY_LINK_POLICY,
    discovery_timeout_s: float = DISCOVERY_TIMEOUT_S,
    on_progress: Progress | None = None,
) -> UploadReport:
    """Upload `job` to its vehicle and verify it by reading it back (see the module doc)."""
    clock = _Clock(link.clock())
    clock.clock = link.clock
    n = len(job.items)

    def progress(stage: str, fraction: float) -> None:
        if on_progress is not None:
            on_progress(job.sysid, stage, fraction)

    def report(
        stage: str,
        *,
        error: str | None,
        verified: bool = False,
        flavour_used: str | None = None,
        differences: Sequence[str] = (),
        vehicle_items: int | None = None,
    ) -> UploadReport:
        if error is not None:
            log.warning("vehicle %d: %s", job.sysid, error)
        progress("done" if error is None else "failed", 1.0 if error is None else 0.0)
        return UploadReport(
            job.sysid,
            job.name,
            n,
            clock.elapsed_s(),
            clock.retries,
            verified,
            stage,
            flavour_used,
            error,
            tuple(differences[:20]),
            vehicle_items,
            link.time_scale,
        )

    progress("discover", 0.0)
    info = await link.wait_vehicle(job.sysid, min(discovery_timeout_s, timeout_s))
    if info is None:
        return report(
            "discover",
            error=(
                f"no HEARTBEAT from vehicle {job.sysid} on {link.url} within "
                f"{min(discovery_timeout_s, timeout_s):.0f} s; check --connect, that the vehicle "
                "is on, and its sysid (--sysid)"
            ),
        )
    used = _vehicle_flavour(info, flavour)
    problem = _flavour_problem(job, used, info.flavour)
    if problem is not None:
        return report("flavour", error=problem, flavour_used=used)
    rtt = RttEstimator()
    first_s = link.clock()
    while True:
        try:
            upload = Upload(
                info.sysid,
                info.compid,
                MISSION,
                job.items,
                link.send_to(info.sysid),
                policy,
                rtt=rtt,
                source_system=link.settings.sysid,
                source_component=link.settings.compid,
            )
        except MissionValidationError as exc:
            return report("upload", error=f"{job.name}: {exc}", flavour_used=used)
        result = await link.run_transfer(
            upload,
            timeout_s=clock.remaining_s(timeout_s),
            on_progress=lambda f: progress("upload", f),
        )
        clock.retries += result.retries
        waited_s = link.clock() - first_s
        if result.outcome is not Outcome.NO_SPACE or waited_s + 1.0 > NO_SPACE_RETRY_S:
            break
        log.info(
            "vehicle %d: NO_SPACE %.1f s after the first try: asking again", job.sysid, waited_s
        )
        clock.retries += 1
        await asyncio.sleep(1.0 / link.time_scale)
    if not result.ok:
        error = result.message
        if result.outcome is Outcome.CANCELLED:
            error = (
                f"upload to vehicle {job.sysid} did not finish within --timeout-s "
                f"{timeout_s:g} s ({result.message}); check the link and retry"
            )
        if used != "ardupilot":
            return report("upload", error=error, flavour_used=used)
        # ArduPilot is not atomic: say what the vehicle holds now.
        back = await _download(link, info, policy, rtt, max(5.0, clock.remaining_s(timeout_s)))
        clock.retries += back.retries
        if back.ok:
            diffs = compare_items(job.items, back.items, flavour=used)
            state = (
                "the vehicle holds the new mission (all items arrived before the failure)"
                if not diffs
                else f"the vehicle now holds a partial mission ({len(back.items)} items, "
                f"{len(diffs)} differences from the plan): do not fly it, re-upload"
            )
            return report(
                "upload",
                error=f"{error}; read-back: {state}",
                flavour_used=used,
                differences=diffs,
                vehicle_items=len(back.items),
            )
        return report(
            "upload",
            error=f"{error}; its mission could not be read back "
            "(ArduPilot may hold a partial mission): re-upload before flying",
            flavour_used=used,
        )
    check = ReadBack(job.items, flavour=used)
    back = await _download(
        link,
        info,
        policy,
        rtt,
        clock.remaining_s(timeout_s),
        on_progress=lambda f: progress("verify", f),
        check=check,
    )
    clock.retries += back.retries
    if not back.ok:
        return report(
            "verify",
            flavour_used=used,
            error=(
                f"uploaded, but the read-back failed ({back.message}); the mission is unverified: "
                "do not start it, retry the upload"
            ),
        )
    diffs = check.problems()
    if diffs:
        return report(
            "verify",
            flavour_used=used,
            differences=diffs,
            vehicle_items=len(back.items),
            error=(
                f"read-back differs from the upload in {len(diffs)} place(s), first: "
                f"{diffs[0]}; the mission is unverified: do not start it"
            ),
        )
    return report(
        "done", error=None, verified=True, flavour_used=used, vehicle_items=len(back.items)
    )


async def upload_fleet(
    link: MavlinkLink,
    jobs: Sequence[VehicleJob],
    *,
    flavour: str | None = None,
    timeout_s: float = DEFAULT_TIMEOUT_S,
    policy: TimeoutPolicy = LOSSY_LINK_POLICY,
    discovery_timeout_s: float = DISCOVERY_TIMEOUT_S,
    on_progress: Progress | None = None,
) -> tuple[UploadReport, ...]:
    """`upload_and_verify` for every job, concurrently; reports in the order of `jobs`."""
    return tuple(
        await asyncio.gather(
            *(
                upload_and_verify(
                    link,
                    job,
                    flavour=flavour,
                    timeout_s=timeout_s,
                    policy=policy,
                    discovery_timeout_s=discovery_timeout_s,
                    on_progress=on_progress,
                )
                for job in jobs
            )
        )
    )


async def download(
    link: MavlinkLink,
    sysid: int,
    *,
    timeout_s: float = DEFAULT_TIMEOUT_S,
    policy: TimeoutPolicy = LOSSY_LINK_POLICY,
    discovery_timeout_s: float = DISCOVERY_TIMEOUT_S,
) -> DownloadReport:
    """The mission on vehicle `sysid`; raises the transfer's `MissionTransferError`, or
    `LinkError` when the vehicle is not heard."""
    from gcs.link.endpoint import LinkError

    start_s = link.clock()
    info = await link.wait_vehicle(sysid, min(discovery_timeout_s, timeout_s))
    if info is None:
        raise LinkError(
            f"no HEARTBEAT from vehicle {sysid} on {link.url} within "
            f"{min(discovery_timeout_s, timeout_s):.0f} s; check --connect, that "
            "the vehicle is on, and --sysid"
        )
    result = await _download(
        link, info, policy, RttEstimator(), max(0.0, timeout_s - (link.clock() - start_s))
    )
    result.raise_for_outcome()
    return DownloadReport(
        sysid,
        info.compid,
        info.flavour,
        result.items,
        link.clock() - start_s,
        result.retries,
        link.home_e7(sysid),
    )


__all__ = [
    "DEFAULT_TIMEOUT_S",
    "LOSSY_LINK_POLICY",
    "DownloadReport",
    "UploadReport",
    "download",
    "upload_and_verify",
    "upload_fleet",
]
