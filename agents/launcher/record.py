"""What a run records besides the trajectory: the partitions the topology manager saw, the robots' plant events,
the processes that moved to another router or held while no launcher led the run, and the run's own figures for
metrics.json (with `swarm.run_figures`)."""

from __future__ import annotations

import dataclasses

import zenoh

from agents.kinds import Mode
from agents.launcher.collection import Collected
from agents.runtime.process import peak_rss_mb
from agents.runtime.waits import decoded
from swarm.metrics import safety_figures
from swarm.run_figures import realtime_figures, report_figures, safety_log, sensing_figures
from swarm.scenario import Scenario
from swarm.wire import messages as msg
from swarm.wire.outages import Hold, RouterMove, decode_hold, decode_router_move


class RunRecord:
    """`status(line)` is told what a person should see (a partition, a plant's event)."""

    def __init__(self, scn: Scenario, collected: Collected, status):
        self.scn, self.collected, self.status = scn, collected, status
        self.partitions: list[dict] = []  # the robots the topology manager could not hear, and when
        self.plant_events: list[dict] = []  # what the robots' plants reported (a ROS 2 robot's stale pose)
        self.reports: list[dict] = []
        self.moves: list[RouterMove] = []  # processes that moved to another router of the mesh
        self.holds: list[Hold] = []  # processes that held while no launcher led the run

    def on_partition(self, sample: zenoh.Sample) -> None:
        unheard = decoded(msg.decode_partition, sample.payload.to_bytes())
        if unheard is None:
            return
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
        event = decoded(msg.decode_robot_event, sample.payload.to_bytes())
        if event is None:
            return
        rid, step, text = event.robot_id, event.step, event.text
        self.plant_events.append({"robot": rid, "step": step, "t": step * self.scn.dt, "text": text})
        self.status(f"robot {rid} at t = {step * self.scn.dt:.2f} s: {text}")

    def on_moved(self, sample: zenoh.Sample) -> None:
        """A process that moved to another router, or held while no launcher led the run (swarm.wire.outages)."""
        payload = sample.payload.to_bytes()
        move = decoded(decode_router_move, payload)
        if move is not None:
            self.moves.append(move)
            self.status(f"{move.process} moved from the router at {move.from_endpoint} to {move.to_endpoint} "
                        f"({move.away_s:.2f} s without a router)")
            return
        hold = decoded(decode_hold, payload)
        if hold is not None:
            self.holds.append(hold)

    def outage_figures(self, outages: list[dict], start_wall_s: float) -> list[dict]:
        """metrics.json's `launcher_outages`: each time the run had no launcher (from, to: seconds of the run's
        wall clock since its start) with the processes that held meanwhile, the step they held at and the steps
        their wall clock went on (realtime)."""
        out = []
        for o in outages:
            held = [h for h in self.holds if o["from_s"] - 1.0 <= h.to_wall_s - start_wall_s <= o["to_s"] + 10.0]
            out.append({**o, "held_processes": sorted({h.process for h in held}),
                        "held_at_step": min((h.at_step for h in held), default=o["at_step"]),
                        "steps_held": max((h.steps for h in held), default=0)})
        return out

    def figures(self, *, mode: Mode, restarts: list[msg.Restart], membership: list[dict], startup_s: float,
                endpoint: str, namespace: str, start_wall_s: float = 0.0, outages: list[dict] = ()) -> dict:
        """The run's own figures for metrics.json (swarm.run_figures), and `reports` for reports.json."""
        reports = self.collected.ordered_reports()
        self.reports = [{k: getattr(r, k) for k in msg.Report.__dataclass_fields__ if k != "age_hist"} for r in reports]
        figures = report_figures(reports, dropped_elsewhere=self.collected.dropped_count())
        out = {k: figures[k] for k in ("robot_pids", "max_robot_rss_mb")}
        out["launcher_peak_rss_mb"] = peak_rss_mb()
        out.update({k: figures[k] for k in ("dropped_messages", "resent_messages")})
        out.update({
            "startup_seconds": startup_s,
            "restarts": [dataclasses.asdict(r) for r in restarts],
            "membership": membership,
            "partitions": self.partitions,
            "checkpoints_held": self.collected.checkpoints_held(),
            "endpoint": endpoint,
            "namespace": namespace,
            "router_moves": [{"process": m.process, "from": m.from_endpoint, "to": m.to_endpoint,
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
        return out
