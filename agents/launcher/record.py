"""What a run records besides the trajectory: the partitions the topology manager saw, the robots' plant events,
the processes that moved to another router or held while no launcher led the run, and the run's own figures for
metrics.json (with `swarm.run_figures`)."""

from __future__ import annotations

import zenoh

from agents.kinds import Mode
from agents.launcher.collection import Collected
from agents.runtime.process import peak_rss_mb
from agents.runtime.receipt import Drops, decoded
from swarm.metrics import safety_figures
from swarm.run_figures import realtime_figures, report_figures, safety_log, sensing_figures
from swarm.scenarios import Scenario
from swarm.wire import messages as msg
from swarm.wire.outages import Hold, RouterMove
from swarm.wire.report import Report


class RunRecord:
    """`status(line)` is told what a person should see (a partition, a plant's event); `drops` counts what the
    launcher dropped (malformed or foreign messages)."""

    def __init__(self, scn: Scenario, collected: Collected, status, drops: Drops):
        self.scn, self.collected, self.status, self.drops = scn, collected, status, drops
        self.dropped_by: dict[str, int] = {}  # what each process without a report of its own said it dropped
        self.partitions: list[dict] = []  # the robots the topology manager could not hear, and when
        self.plant_events: list[dict] = []  # what the robots' plants reported (a ROS 2 robot's stale pose)
        self.reports: list[dict] = []
        self.moves: list[RouterMove] = []  # processes that moved to another router of the mesh
        self.holds: list[Hold] = []  # processes that held while no launcher led the run

    def on_partition(self, sample: zenoh.Sample) -> None:
        partition = decoded(msg.Partition.decode, sample.payload.to_bytes(), self.drops)
        if partition is None:
            return
        unheard = partition.unheard
        step = self.collected.swarm_step()
        if step >= self.scn.steps and not (self.partitions and self.partitions[-1]["healed_at_step"] is None):
            return  # the run is over: its robots are leaving, not cut off
        if self.partitions and self.partitions[-1]["healed_at_step"] is None:
            self.partitions[-1]["healed_at_step"] = step
        if unheard:
            self.partitions.append({"unheard": unheard, "at_step": step, "healed_at_step": None})
            self.status(f"partition: the topology manager cannot hear robot{'s' if len(unheard) > 1 else ''} "
                        f"{', '.join(map(str, unheard))} (at step {step})")
        elif self.partitions:
            self.status(f"partition healed at step {step}")

    def on_robot_event(self, sample: zenoh.Sample) -> None:
        event = decoded(msg.RobotEvent.decode, sample.payload.to_bytes(), self.drops)
        if event is None:
            return
        rid, step, text = event.robot_id, event.step, event.text
        self.plant_events.append({"robot": rid, "step": step, "t": step * self.scn.dt, "text": text})
        self.status(f"robot {rid} at t = {step * self.scn.dt:.2f} s: {text}")

    def on_moved(self, sample: zenoh.Sample) -> None:
        """A process that moved to another router, or held while no launcher led the run (swarm.wire.outages)."""
        payload = sample.payload.to_bytes()
        move = decoded(RouterMove.decode, payload)
        if move is not None:
            self.moves.append(move)
            self.status(f"{move.process} moved from the router at {move.from_endpoint} to {move.to_endpoint} "
                        f"({move.away_s:.2f} s without a router)")
            return
        hold = decoded(Hold.decode, payload, self.drops)
        if hold is not None:
            self.holds.append(hold)

    def on_dropped(self, sample: zenoh.Sample) -> None:
        """What the reference, the topology manager or the viewer dropped, told once its run is over."""
        d = decoded(msg.Dropped.decode, sample.payload.to_bytes(), self.drops)
        if d is not None:
            self.dropped_by[str(d.process)] = d.count

    def outage_figures(self, outages: list[dict], start_wall_s: float) -> list[dict]:
        """metrics.json's `launcher_outages`: each time the run had no launcher (from, to: seconds of the run's
        wall clock since its start) with the processes that held meanwhile, the step they held at and the steps
        their wall clock went on (realtime)."""
        out = []
        for o in outages:
            held = [h for h in self.holds if o["from_s"] - 1.0 <= h.to_wall_s - start_wall_s <= o["to_s"] + 10.0]
            out.append({**o, "held_processes": sorted({str(h.process) for h in held}),
                        "held_at_step": min((h.at_step for h in held), default=o["at_step"]),
                        "steps_held": max((h.steps for h in held), default=0)})
        return out

    def figures(self, *, mode: Mode, restarts: list[msg.Restart], membership: list[dict], startup_s: float,
                endpoint: str, namespace: str, start_wall_s: float = 0.0, outages: list[dict] = ()) -> dict:
        """The run's own figures for metrics.json (swarm.run_figures), and `reports` for reports.json."""
        reports = self.collected.ordered_reports()
        self.reports = [{k: getattr(r, k) for k in Report.__dataclass_fields__ if k != "age_hist"} for r in reports]
        by_process = {**{f"robot {r.robot_id}": r.dropped for r in reports}, **self.dropped_by,
                      "launcher": self.drops.count}
        figures = report_figures(reports, dropped_elsewhere=self.drops.count + sum(self.dropped_by.values()))
        out = {k: figures[k] for k in ("robot_pids", "max_robot_rss_mb")}
        out["launcher_peak_rss_mb"] = peak_rss_mb()
        out.update({k: figures[k] for k in ("dropped_messages", "resent_messages")})
        out["dropped_by_process"] = {name: n for name, n in sorted(by_process.items()) if n}
        out.update({
            "startup_seconds": startup_s,
            "restarts": [r.as_record() for r in restarts],
            "membership": membership,
            "partitions": self.partitions,
            "checkpoints_held": self.collected.checkpoints_held(),
            "journal_syncs": self.collected.syncs,  # --journal-sync checkpoint: the fsyncs at the team's checkpoints
            "endpoint": endpoint,
            "namespace": namespace,
            "router_moves": [{"process": str(m.process), "from": m.from_endpoint, "to": m.to_endpoint,
                              "at_s": m.at_wall_s - start_wall_s, "away_s": m.away_s} for m in self.moves],
            "launcher_outages": self.outage_figures(list(outages), start_wall_s),
        })
        if "plants" in figures:
            out.update(plants=figures["plants"], stale_pose_steps=figures["stale_pose_steps"],
                       plant_events=self.plant_events)
        if mode == Mode.REALTIME:
            out.update(realtime_figures(reports, self.scn.dt))
        if self.scn.safety is not None:
            out["safety"] = {**safety_figures(self.scn, safety_log(reports, self.scn.index_of)),
                             **sensing_figures(reports, self.scn.dt)}
        elif self.scn.communication is not None:  # the robots sense each other for their links alone
            out["sensing"] = sensing_figures(reports, self.scn.dt)
        if self.scn.network is not None:  # per robot id, as swarm simulate's (its last incarnation's report)
            out["network"] = {str(r.robot_id): r.network for r in reports if r.network is not None}
        return out
