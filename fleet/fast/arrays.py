"""A scenario as the arrays the fast engine's kernels read, and the arrays they keep and write.

The kernels take three structures, each a named tuple of arrays (numba compiles named tuples
of arrays and numbers in nopython mode):

* :class:`ScenarioArrays`: the run's constants, in three parts: :class:`LawArrays` (what the
  paper's law reads, for every agent at once), :class:`RadioArrays` (the links and the range
  filter) and :class:`MonitorArrays` (the constraints the monitor checks);
* :class:`State`: what changes from step to step (poses, the links' positions, the neighbour
  memory, the law's own memory, the monitor's);
* :class:`Rows`: the record's row buffers, a step a row.

Every constant is computed here with the same float operations, in the same order, as
:mod:`agent.params`, :mod:`agent.lbf`, :class:`~fleet.core.geometry.RangeFilter` and
:class:`~fleet.supervisor.monitor.Monitor` compute it, so that the kernels make the same floats;
the law's constants are made from the very :class:`~agent.lbf.PaperParams` each agent's
:class:`~agent.lbf.PaperLaw` is built from (:func:`law_arrays`).

(Named for what it holds: the arrays. :mod:`agent.plan` is an agent process's start-up plan.)
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from agent.cbf_qp import VELOCITY_WINDOW, CbfQpLaw
from agent.lbf import PHI_DOT_MODES, PaperParams
from agent.params import law_name, paper_params
from agent.safe import SafeOptions
from fleet.core.config import Scenario
from world.air import air_stream, broadcast_bits, packet_error_rate
from world.medium import Medium, pair_stream
from world.radio import (
    LinkParams,
    default_params,
    link_params,
    link_stream,
    trace_due,
    trace_points,
)

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
Bools = npt.NDArray[np.bool_]
#: the row buffers' room for near agent pairs, per agent and row, to start with (the driver
#: makes it larger when a row needs more)
NEAR_PER_AGENT = 2


def unsupported(sc: Scenario, numba: bool) -> str | None:
    """The first option of ``sc`` the fast engine does not implement (with numba, or with
    numpy alone), named as in the TOML file, or None when it runs the whole scenario.

    The fast engine's radio is world/radio.py's with numba: the perfect one, or the link model
    (loss, bursts, distance loss, delay and jitter, per-link overrides, on each link's own
    MT19937 stream), the medium's duplicates, line of sight and path loss with shadowing
    (world/medium.py, each pair's shadowing on its own stream) and the air (world/air.py:
    queues, air time, ALOHA and CSMA, bit errors; each radio on its own stream), replayed
    traces and skewed clocks, with every fault kind (fleet.core.faults); numpy alone runs the
    perfect radio with no faults. The agents'
    neighbour memory (agent/memory.py) both implement."""
    if not sc.unicycles:
        return 'robots other than the unicycle (model = "diff_drive"): not in the fast engine yet'
    if sc.skewed and not numba:
        return "agents' clock_offset and clock_drift_ppm (skewed clocks) without numba"
    if sc.links.active and not numba:
        return "[links] (the link model) without numba"
    if sc.faults and not numba:
        return "[[faults]] without numba"
    laws = {sc.controller.law} | {a.law for a in sc.agents if a.law is not None}
    if not laws <= {"paper", "safe", "cbf_qp"}:
        return 'controller.law (a law other than "paper", "safe" and "cbf_qp")'
    if laws - {"paper"} and not numba:
        return f"controller.law = {sorted(laws - {'paper'})[0]!r} without numba"
    if sc.controller.phi_dot == "analytic" and not numba:
        return "controller.phi_dot = \"analytic\" without numba (pip install -e '.[fast]')"
    return None


class LawArrays(NamedTuple):
    """The paper's law's constants for every agent at once (agent n, config order).

    Agent n's static circles (region if encoded, then obstacles) are ``st_off[n]:st_off[n+1]``,
    with their goal side as lbf_eval computes it: cg, a = kg*gcg_x, b = kg*gcg_y, 1/cg (a, b,
    icg are 0 where the circle blocks the goal, cg <= 0). Its links (the agents it hears, in
    hearing order) are ``ln_off[n]:ln_off[n+1]``, with ``ln_dd = (r_i + r_j)^2``."""

    gx: F64
    gy: F64
    k: F64
    neg_lam: F64
    st_off: I64
    st_px: F64
    st_py: F64
    st_dd: F64
    st_s: F64
    st_cg: F64
    st_a: F64
    st_b: F64
    st_icg: F64
    st_err: Bools  # computing kg raised in lbf_eval (inverse, cg*cg == 0)
    ln_off: I64
    ln_dd: F64
    inverse: bool
    mode: int  # the phi-dot method (agent.lbf.PHI_DOT_MODES)
    hold: float
    dm1: float  # delta - 1
    e_scale: float  # 1/delta - 1
    e_v: float  # 1/delta


#: no values (the link model's arrays of a radio without it; never written)
_NONE: F64 = np.zeros(0, dtype=np.float64)
_NONE_I: I64 = np.zeros(0, dtype=np.int64)
_NONE_B: Bools = np.zeros(0, dtype=np.bool_)

#: RadioArrays.mac: world.air.Air.mac as a number
MAC_NONE = 0
MAC_ALOHA = 1
MAC_CSMA = 2

#: RadioArrays.los: world.medium.Medium.los as a number
LOS_OFF = 0
LOS_BLOCK = 1
LOS_ATTENUATE = 2


class RadioArrays(NamedTuple):
    """The allowed links i <- j in RangeFilter order (grouped by hearer, as LawArrays' links),
    the range filter's (2 R0)^2, the sensing noise and the neighbour memory's timeout; with
    the link model (``model``), each link's parameters as world.radio.LinkParams has them
    (``lp_*``, empty without it) and the range 2 R0 the distance loss is taken over."""

    ln_i: I64
    ln_j: I64
    r2: float
    noise: float  # [sensing] position_noise
    timeout: float  # [network] neighbour_timeout
    model: bool = False  # [links] is active: world.radio.Radio's _fate for every message
    faults: bool = False  # [[faults]]: links cut and agents off (State.cut, State.off)
    wr: float = 0.0  # 2 R0
    lp_latency: F64 = _NONE
    lp_jitter: F64 = _NONE
    lp_loss: F64 = _NONE
    lp_bad: F64 = _NONE  # LinkParams.p_bad
    lp_good: F64 = _NONE  # LinkParams.p_good
    lp_edge: F64 = _NONE  # edge_loss
    lp_start: F64 = _NONE  # edge_start
    # the medium (world/medium.py; the air is not here): duplicates' probability; the
    # delivered messages' delays kept (LinkCounts.mean_delay); line of sight (LOS_*) past
    # the obstacle discs (x, y, r); path loss: the SNR's constant part, its slope in
    # log10(d / d0), d0, the threshold, the loss per obstacle crossed; shadowing's sigma and
    # distance, each link's pair of agents (a row of State.sh_*) and whether its hearer's
    # id is the larger of the two (Shadowing.value's swap)
    duplicate: float = 0.0
    timing: bool = False
    los: int = LOS_OFF
    ob_x: F64 = _NONE
    ob_y: F64 = _NONE
    ob_r: F64 = _NONE
    pathloss: bool = False
    budget: float = 0.0
    slope: float = 0.0
    d0: float = 1.0
    snr_min: float = 0.0
    ob_loss: float = 0.0
    sigma: float = 0.0
    sh_dist: float = 1.0
    ln_pair: I64 = _NONE_I
    ln_swap: Bools = _NONE_B
    # the air (world/air.py; ber with it or alone): on (bitrate > 0), the mac (MAC_*),
    # each radio's air time per broadcast and the longest, the queue's length, the bit error
    # rate and each sender's PER; the links by source (world.radio.Radio.by_source: links
    # src_links[src_off[a]:src_off[a + 1]] have source a, in link order)
    air: bool = False
    mac: int = 0
    tau: F64 = _NONE
    tau_max: float = 0.0
    qcap: int = 1
    ber: float = 0.0
    per: F64 = _NONE
    src_off: I64 = _NONE_I
    src_links: I64 = _NONE_I
    # skewed clocks (agent.memory.clock_time): each agent's clock_offset (s) and
    # clock_drift_ppm
    skewed: bool = False
    ck_off: F64 = _NONE
    ck_drift: F64 = _NONE


class MonitorArrays(NamedTuple):
    """The monitor's constraints: the agents' radii (each agent pair's d = r_a + r_b, the
    pairs found with a cell list, :func:`fleet.fast.kernel.pairs`), (agent, obstacle) pairs,
    the region per agent, the goal tolerance, and the record's ``near_c``."""

    rad: F64
    rmax: float
    near_c: float
    ob_a: I64
    ob_px: F64
    ob_py: F64
    ob_dd: F64
    rg_px: float
    rg_py: float
    rg_dd: F64
    proximity: Bools
    tol: float


class SafeArrays(NamedTuple):
    """``law = "safe"`` (agent.safe.SafeLaw) as the kernel reads it: which agents run it
    (``on``; ``some``: any), their gains, the static circles' d (LawArrays' order), each
    link's touching distance and whether its source hears the hearer back (``mutual``), and
    ``[controller.safe]``, which every agent that runs it shares."""

    some: bool
    on: Bools
    k: F64
    lam: F64
    dt: float
    st_d: F64
    ln_d: F64
    ln_mutual: Bools
    clamp: bool
    gamma: float
    margin: float
    escape: bool
    escape_zone: float
    escape_time: float
    escape_hold: float
    one_way_margin: float
    closing_speed: float
    escape_miss: float
    stall: bool
    stall_time: float
    stall_progress: float
    circulate_time: float


class CbfArrays(NamedTuple):
    """``law = "cbf_qp"`` (agent.cbf_qp.CbfQpLaw) as the kernel reads it: which agents run it
    (``on``; ``some``: any), the projection l, the barrier gain, the velocity window, each
    static circle's inflated D^2 and side (LawArrays' order), and each link's D^2, share (1/2
    for a neighbour that hears back) and whether it is deaf (does not)."""

    some: bool
    on: Bools
    dt: float
    ell: float
    gain: float
    window: float
    st_dd: F64
    st_sg: F64
    ln_dd: F64
    ln_share: F64
    ln_deaf: Bools


class ScenarioArrays(NamedTuple):
    """A scenario's constants, config order throughout (agent n is ``sc.ids[n]``)."""

    n: int
    dt: float
    law: LawArrays
    safe: SafeArrays
    cbf: CbfArrays
    radio: RadioArrays
    monitor: MonitorArrays
    x0: F64
    y0: F64
    th0: F64


class RadioState(NamedTuple):
    """What the radio's medium and air change from step to step: a structure of its own,
    beside :class:`State` (numba's threaded loop, which takes State, takes a tuple of at most
    100 fields: NUMBA_PARFOR_MAX_TUPLE_SIZE)."""

    # the medium (RadioArrays' part of it): per link, the messages the line of sight
    # blocked, the copies delivered, the SNRs' sum and number, the delivered messages'
    # delays' sum and number (world.radio.LinkCounts'); per pair of agents, its shadowing's
    # MT19937 stream (world.medium.pair_stream) and world.medium._Shade (k -1: none yet)
    blocked_los: I64
    duplicated: I64
    snr_sum: F64
    snr_n: I64
    delay_sum: F64
    delay_n: I64
    sh_mt: I64
    sh_mti: I64
    sh_x: F64
    sh_k: I64
    sh_ax: F64
    sh_ay: F64
    sh_bx: F64
    sh_by: F64

    # the air (RadioArrays' part of it; empty without it): per link what became of its last
    # message (fleet.core.wire.AIR_FATES' index) and the air's counts (collided, corrupted,
    # dropped from the queue), whether it carries this step's broadcasts (scratch); per radio
    # its MT19937 stream (world.air.air_stream), its queue (a ring: ready time, step,
    # position; q_head, q_len), when its last broadcast ends, whether a try is pending, and
    # whether its queue dropped one this step; the broadcasts on the air or recently
    # (world.air.Tx, tx_len[0] of them), the settled ones of this step in the order they
    # ended (scratch), csma's tries (a heap by time, then sequence: tr_len[0] of them, the
    # sequence's count in tr_seq_n[0]) and who is in range of whom (N x N, scratch)
    fates: npt.NDArray[np.uint8]
    collided: I64
    corrupted: I64
    queued_drop: I64
    carry: Bools
    air_mt: I64
    air_mti: I64
    q_ready: F64
    q_k: I64
    q_x: F64
    q_y: F64
    q_head: I64
    q_len: I64
    busy: F64
    trying: Bools
    dropped: Bools
    tx_sender: I64
    tx_k: I64
    tx_x: F64
    tx_y: F64
    tx_start: F64
    tx_end: F64
    tx_settled: Bools
    tx_len: I64
    st_idx: I64
    tr_at: F64
    tr_seq: I64
    tr_a: I64
    tr_len: I64
    tr_seq_n: I64
    near: Bools


class State(NamedTuple):
    """What the kernels change from step to step."""

    # the world: poses, and the commands (u, omega) being applied
    px: F64
    py: F64
    pth: F64
    cu: F64
    com: F64
    # the radio, per link: in range, the position last heard, and the noise draws (from
    # nbuf[npos[0]] on)
    up: Bools
    hx: F64
    hy: F64
    nbuf: F64
    npos: I64
    # the neighbour memory, per link: used now, the send time of the newest position
    # delivered (NaN: none yet), and the run's counts (the monitor's age statistics, the
    # radio's messages: sent, delivered and lost, as world.radio.LinkCounts)
    use: Bools
    mem_t: F64
    ln_age: I64  # the age of the position used, in steps (as NeighbourMemory.usable's)
    age_sum: I64  # in steps
    age_n: I64
    age_max: I64
    sent: I64
    delivered: I64
    lost: I64
    blocked: I64
    # the link model (empty without it): each link's MT19937 stream (world.radio.link_stream's
    # state: 624 words and the index of the next), its Gilbert-Elliott state, and the messages
    # in flight, in the order they were sent (pd_len[0] of them): arrival step, link, the
    # position and the step it was sent
    mt: I64
    mti: I64
    bad: Bools
    pd_k: I64
    pd_n: I64
    pd_x: F64
    pd_y: F64
    pd_ks: I64
    pd_dup: Bools
    pd_len: I64
    # the link model and faults: each link's state as the monitor keeps it
    # (kernel.links_quiet)
    lstate: I64
    # the faults on (the driver sets them at every step one starts or ends, from
    # fleet.core.faults.FaultSchedule): the steps [epoch[0], epoch[1]) they hold for, the
    # agents killed or frozen (no command, radio off) and the links cut
    epoch: I64
    off: Bools
    cut: Bools
    # [links] trace: the next step a traced link's values change at (the driver sets them
    # in RadioArrays' lp_* then, and this to the next; NEVER: none)
    tr_next: I64
    # the safe law's own state (SafeArrays.on's agents; empty without them), agent.safe's
    # SafeLaw's: per agent the last progress (p_t NaN: none), the circulation, backing out
    # (-1 none, 0 no, 1 yes) and the last escape; per link the neighbour's track (the time,
    # position and velocity of its last sample, NaN velocity until two), the side of its
    # course to leave to (0: none) and whether it is fled this step
    sf_p_t: F64
    sf_p_e: F64
    sf_c_until: F64
    sf_c_side: F64
    sf_c_has: Bools
    sf_c_x: F64
    sf_c_y: F64
    sf_reverse: I64
    sf_e_until: F64
    sf_e_x: F64
    sf_e_y: F64
    sf_tr_has: Bools
    sf_tr_t: F64
    sf_tr_x: F64
    sf_tr_y: F64
    sf_tr_vx: F64
    sf_tr_vy: F64
    sf_side: F64
    sf_threat: Bools
    # the CBF-QP law's own state (CbfArrays.on's agents; empty without them): per link the
    # neighbour's velocity estimate (CbfQpLaw._velocity: its reference sample and velocity),
    # and the rows of one agent's QP (scratch: ax, ay, b, then those kept, 6 x room)
    cq_has: Bools
    cq_x: F64
    cq_y: F64
    cq_t: F64
    cq_vx: F64
    cq_vy: F64
    cq_scr: F64
    # the monitor: the links up and the goals reached at the last step observed, the quiet
    # steps' minima, the constraints violated at the last step computed (its violated set)
    prev_up: Bools
    reached: Bools
    mins: F64
    # the agent pairs violated (c < 0 or NaN) as sorted keys a * n + b (a < b): viol_n[0] of
    # them (-1: more than the buffer holds, not known), and the step's new ones (scratch)
    viol_n: I64
    viol_key: I64
    viol_new: I64
    viol_obstacles: Bools
    viol_region: Bools
    # the law's memory: phi and t of the last update per agent (NaN: none), the positions
    # used over each link at the last update (the analytic phi-dot's velocities), and
    # scratch rows (one block per agent when the commands run across threads)
    phi_prev: F64
    t_prev: F64
    prev_hx: F64
    prev_hy: F64
    prev_has: Bools
    scr: F64
    # the cell list of the agents' positions (kernel.build_cells), rebuilt at every step: each
    # agent's cell and bucket (-1: not finite), the agents bucket by bucket (cell_start:
    # len buckets + 2, the last bucket always empty), a cursor per bucket and how cells map to
    # buckets; each agent's least c over the others, and one agent's partners (scratch)
    cell_x: I64
    cell_y: I64
    cell_b: I64
    cell_start: I64
    cell_cur: I64
    cell_order: I64
    cell_par: I64
    least: F64
    tmp_b: I64
    tmp_c: F64


class Rows(NamedTuple):
    """The record's row buffers: a step a row (the constraint values only when recording).

    ``least``: each agent's least c over the other agents; the near agent pairs of row r
    (c < near_c or NaN, sorted by (a, b)) are ``near_off[r]:near_off[r + 1]`` of near_a,
    near_b, near_v (an offset past the buffers' end: they were too short for that row)."""

    x: F64
    y: F64
    theta: F64
    u: F64
    omega: F64
    V: F64
    phi: F64
    status: I64
    up: Bools
    use: Bools
    age: I64  # in steps
    least: F64
    near_off: I64
    near_a: I64
    near_b: I64
    near_v: F64
    c_obstacles: F64
    c_region: F64


def _f(values: Sequence[float]) -> F64:
    return np.array(values, dtype=np.float64)


def _i(values: Sequence[int]) -> I64:
    return np.array(values, dtype=np.int64)


_Static = tuple[float, float, float, float, float, float, float, float, bool]


def _goal_side(
    circle: tuple[float, float, float, float], gx: float, gy: float, inverse: bool
) -> _Static:
    """One static circle with its goal side: (px, py, d*d, s, cg, a, b, icg, err)."""
    px, py, d, s = circle
    dd = d * d
    qx = gx - px
    qy = gy - py
    cg = s * (qx * qx + qy * qy - dd)
    ca = cb = icg = 0.0
    err = False
    if cg > 0.0:
        gcgx = 2.0 * s * qx
        gcgy = 2.0 * s * qy
        if inverse:
            if cg * cg == 0.0:
                err = True
                kg = 0.0
            else:
                kg = -1.0 / (cg * cg)
        else:
            kg = -1.0 / cg
        ca = kg * gcgx
        cb = kg * gcgy
        icg = 1.0 / cg
    return (px, py, dd, s, cg, ca, cb, icg, err)


def law_arrays(params: Sequence[PaperParams]) -> LawArrays:
    """The law's constants of the agents whose laws ``params`` build (agent n's links are its
    ``neighbour_radius``, in that order). The options every agent's law shares (delta, the
    barrier, phi-dot, hold_gradient) must be the same; ValueError otherwise."""
    first = params[0] if params else None
    if first is not None and any(
        (p.delta, p.inverse, p.phi_dot, p.hold_gradient)
        != (first.delta, first.inverse, first.phi_dot, first.hold_gradient)
        for p in params
    ):
        raise ValueError("the fast engine runs one set of law options for every agent")
    inverse = first.inverse if first is not None else False
    delta = first.delta if first is not None else 1.0
    st: list[_Static] = []
    st_off = [0]
    ln_dd: list[float] = []
    ln_off = [0]
    for p in params:
        gx, gy = p.goal[0], p.goal[1]
        st.extend(_goal_side(c, gx, gy, inverse) for c in p.static)
        st_off.append(len(st))
        for rj in p.neighbour_radius.values():
            d = p.radius + rj
            ln_dd.append(d * d)
        ln_off.append(len(ln_dd))
    return LawArrays(
        gx=_f([p.goal[0] for p in params]),
        gy=_f([p.goal[1] for p in params]),
        k=_f([p.k for p in params]),
        neg_lam=_f([-p.lam for p in params]),
        st_off=_i(st_off),
        st_px=_f([c[0] for c in st]),
        st_py=_f([c[1] for c in st]),
        st_dd=_f([c[2] for c in st]),
        st_s=_f([c[3] for c in st]),
        st_cg=_f([c[4] for c in st]),
        st_a=_f([c[5] for c in st]),
        st_b=_f([c[6] for c in st]),
        st_icg=_f([c[7] for c in st]),
        st_err=np.array([c[8] for c in st], dtype=np.bool_),
        ln_off=_i(ln_off),
        ln_dd=_f(ln_dd),
        inverse=inverse,
        mode=PHI_DOT_MODES[first.phi_dot] if first is not None else 0,
        hold=first.hold_gradient if first is not None else 0.0,
        dm1=delta - 1.0,
        e_scale=1.0 / delta - 1.0,
        e_v=1.0 / delta,
    )


def radio_arrays(sc: Scenario) -> RadioArrays:
    """The allowed links in RangeFilter order, grouped by hearer in config order
    (Scenario.hearing_pairs), as the law's links are."""
    index = {a: n for n, a in enumerate(sc.ids)}
    ln_i: list[int] = []
    ln_j: list[int] = []
    for i, j in sc.hearing_pairs():
        if ln_i and index[i] < ln_i[-1]:
            raise ValueError("hearing pairs not grouped by hearer in config order")
        ln_i.append(index[i])
        ln_j.append(index[j])
    wr = 2.0 * sc.region.R0
    model = sc.links.active
    lp: list[LinkParams] = []
    if model:
        base = default_params(sc.links)
        special = link_params(sc.links)
        lp = [special.get(pair, base) for pair in sc.hearing_pairs()]
    return RadioArrays(
        ln_i=_i(ln_i),
        ln_j=_i(ln_j),
        r2=wr * wr,
        noise=sc.sensing.position_noise,
        timeout=sc.network.neighbour_timeout,
        model=model,
        faults=bool(sc.faults),
        wr=wr,
        lp_latency=_f([p.latency for p in lp]),
        lp_jitter=_f([p.jitter for p in lp]),
        lp_loss=_f([p.loss for p in lp]),
        lp_bad=_f([p.p_bad for p in lp]),
        lp_good=_f([p.p_good for p in lp]),
        lp_edge=_f([p.edge_loss for p in lp]),
        lp_start=_f([p.edge_start for p in lp]),
        **medium_arrays(sc),
        **air_arrays(sc),
        skewed=sc.skewed,
        ck_off=_f([a.clock_offset for a in sc.agents]),
        ck_drift=_f([a.clock_drift_ppm for a in sc.agents]),
    )


def air_arrays(sc: Scenario) -> dict[str, Any]:
    """RadioArrays' air part, as world.air.Air and world.radio.Radio compute it."""
    lk = sc.links
    if not (lk.air or lk.ber > 0.0):
        return {}
    index = {a: n for n, a in enumerate(sc.ids)}
    src = [index[j] for _i, j in sc.hearing_pairs()]
    order = sorted(range(len(src)), key=lambda n: (src[n], n))
    counts = np.bincount(np.array(src, dtype=np.int64), minlength=len(sc.ids))
    bits = [broadcast_bits(lk, i) for i in sc.ids]
    tau = [b / lk.bitrate for b in bits] if lk.air else [0.0 for _ in bits]
    return {
        "air": lk.air,
        "mac": {"none": MAC_NONE, "aloha": MAC_ALOHA, "csma": MAC_CSMA}[lk.mac],
        "tau": _f(tau),
        "tau_max": max(tau, default=0.0),
        "qcap": int(lk.queue),
        "ber": float(lk.ber),
        "per": _f([packet_error_rate(lk.ber, b) for b in bits]),
        "src_off": np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
        "src_links": _i(order),
    }


def medium_arrays(sc: Scenario) -> dict[str, Any]:
    """RadioArrays' medium part, from the very world.medium.Medium the scalar radio uses."""
    lk = sc.links
    if not lk.medium:
        return {}
    discs = [(o.center[0], o.center[1], o.radius) for o in sc.obstacles]
    med = Medium(lk, discs, sc.run.seed)
    of_link, _ = agent_pairs(sc)
    los = {"off": LOS_OFF, "block": LOS_BLOCK, "attenuate": LOS_ATTENUATE}[med.los]
    return {
        "duplicate": float(lk.duplicate),
        "timing": True,
        "los": los,
        "ob_x": _f([d[0] for d in discs]),
        "ob_y": _f([d[1] for d in discs]),
        "ob_r": _f([d[2] for d in discs]),
        "pathloss": med.pathloss,
        "budget": med.budget,
        "slope": med.slope,
        "d0": med.d0,
        "snr_min": med.snr_min,
        "ob_loss": med.ob_loss,
        "sigma": float(med.shadowing.sigma) if med.pathloss else 0.0,
        "sh_dist": float(med.shadowing.distance),
        "ln_pair": _i(of_link),
        "ln_swap": np.array([i > j for i, j in sc.hearing_pairs()], dtype=np.bool_),
    }


def trace_steps(sc: Scenario) -> list[tuple[int, int, LinkParams]]:
    """[links] trace as world.radio.Radio replays it: each change point as (the first step
    it holds at, the link's index, its values), in step order (a link's in time order)."""
    base = default_params(sc.links)
    special = link_params(sc.links)
    pairs = list(sc.hearing_pairs())
    points = trace_points(sc.links, {p: (n, special.get(p, base)) for n, p in enumerate(pairs)})
    dt = sc.run.dt
    out: list[tuple[int, int, int, LinkParams]] = []
    for n, rows in points.items():
        for order, (t_row, prm) in enumerate(rows):
            k = max(0, math.ceil(t_row / dt))
            while k > 0 and trace_due((k - 1) * dt, t_row):
                k -= 1
            while not trace_due(k * dt, t_row):
                k += 1
            out.append((k, n, order, prm))
    out.sort(key=lambda e: (e[0], e[1], e[2]))
    return [(k, n, prm) for k, n, _order, prm in out]


def set_link_params(radio: RadioArrays, n: int, prm: LinkParams) -> None:
    """Link n's values in the kernels' arrays (a trace row replayed)."""
    radio.lp_latency[n] = prm.latency
    radio.lp_jitter[n] = prm.jitter
    radio.lp_loss[n] = prm.loss
    radio.lp_bad[n] = prm.p_bad
    radio.lp_good[n] = prm.p_good
    radio.lp_edge[n] = prm.edge_loss
    radio.lp_start[n] = prm.edge_start


def link_streams(sc: Scenario) -> I64:
    """Every allowed link's world.radio.link_stream, as its state: one row of 625 (the 624
    words of MT19937 and the index of the next), in link order."""
    pairs = list(sc.hearing_pairs())
    seed = sc.run.seed
    words = itertools.chain.from_iterable(link_stream(seed, i, j).getstate()[1] for i, j in pairs)
    return np.fromiter(words, dtype=np.int64, count=625 * len(pairs)).reshape(len(pairs), 625)


def agent_pairs(sc: Scenario) -> tuple[list[int], list[tuple[int, int]]]:
    """Each allowed link's pair of agents (an index into the second list: the pairs {i, j}
    by their ids, lower first, as they first appear in link order)."""
    rows: dict[tuple[int, int], int] = {}
    of_link = []
    for i, j in sc.hearing_pairs():
        key = (i, j) if i <= j else (j, i)
        of_link.append(rows.setdefault(key, len(rows)))
    return of_link, list(rows)


def shadow_streams(sc: Scenario) -> I64:
    """Every pair's world.medium.pair_stream, as :func:`link_streams` has a link's, in
    :func:`agent_pairs`' order (none without shadowing)."""
    lk = sc.links
    if lk.pathloss == "none" or lk.shadowing_db <= 0.0:
        return np.zeros((0, 625), dtype=np.int64)
    pairs = agent_pairs(sc)[1]
    seed = sc.run.seed
    words = itertools.chain.from_iterable(pair_stream(seed, a, b).getstate()[1] for a, b in pairs)
    return np.fromiter(words, dtype=np.int64, count=625 * len(pairs)).reshape(len(pairs), 625)


#: a step past any run (State.epoch's end without faults)
NEVER = 1 << 62
#: the link model's messages in flight to start with, per link (the driver makes room for more)
IN_FLIGHT_PER_LINK = 4


def monitor_arrays(sc: Scenario) -> MonitorArrays:
    """The agents' radii and each (agent, obstacle) pair's constraint, as the monitor has them."""
    rad = [a.radius for a in sc.agents]
    na = len(rad)
    ob_a: list[int] = []
    ob_dd: list[float] = []
    obstacles = [ob for _ in range(na) for ob in sc.obstacles]
    for a_ in range(na):
        for ob in sc.obstacles:
            d = rad[a_] + ob.radius
            ob_a.append(a_)
            ob_dd.append(d * d)
    rg_dd = []
    for r in rad:
        d = sc.region.R0 - r
        rg_dd.append(d * d)
    return MonitorArrays(
        rad=_f(rad),
        rmax=max(rad, default=0.0),
        near_c=sc.record.near_c,
        ob_a=_i(ob_a),
        ob_px=_f([ob.center[0] for ob in obstacles]),
        ob_py=_f([ob.center[1] for ob in obstacles]),
        ob_dd=_f(ob_dd),
        rg_px=sc.region.center[0],
        rg_py=sc.region.center[1],
        rg_dd=_f(rg_dd),
        proximity=np.array([a.proximity for a in sc.agents], dtype=np.bool_),
        tol=sc.run.goal_tolerance,
    )


def safe_arrays(sc: Scenario, params: Sequence[PaperParams]) -> SafeArrays:
    """The safe law's constants, as each agent's SafeLaw makes them from its LawSpec."""
    on = [law_name(sc, i)[0] == "safe" for i in sc.ids]
    st_d = [c[2] for p in params for c in p.static]
    ln_d: list[float] = []
    ln_mutual: list[bool] = []
    heard_by = {i: set(sc.heard_by(i)) for i in sc.ids}
    by_id = dict(zip(sc.ids, params, strict=True))
    for i, j in sc.hearing_pairs():
        p = by_id[i]
        ln_d.append(p.radius + p.neighbour_radius.get(j, p.radius))
        ln_mutual.append(j in heard_by[i])
    o = SafeOptions.of(sc.controller.safe.model_dump())
    k = [p.k for p in params]
    lam = [p.lam for p in params]
    return safe_arrays_of(on, k, lam, st_d, ln_d, ln_mutual, sc.run.dt, o)


def cbf_arrays(sc: Scenario, params: Sequence[PaperParams]) -> CbfArrays:
    """The CBF-QP law's constants, as each agent's CbfQpLaw makes them from its LawSpec."""
    ell = float(CbfQpLaw.projection)
    on = [law_name(sc, i)[0] == "cbf_qp" for i in sc.ids]
    st_dd: list[float] = []
    st_sg: list[float] = []
    for p in params:
        for _px, _py, d, sg in p.static:
            big = float(d) + ell if sg > 0 else max(float(d) - ell, 0.0)
            st_dd.append(big * big)
            st_sg.append(1.0 if sg > 0 else -1.0)
    heard_by = {i: set(sc.heard_by(i)) for i in sc.ids}
    by_id = dict(zip(sc.ids, params, strict=True))
    ln_dd: list[float] = []
    ln_share: list[float] = []
    ln_deaf: list[bool] = []
    for i, j in sc.hearing_pairs():
        p = by_id[i]
        radius = float(p.radius)
        ln_dd.append((radius + float(p.neighbour_radius.get(j, radius)) + ell) ** 2)
        ln_share.append(0.5 if j in heard_by[i] else 1.0)
        ln_deaf.append(j not in heard_by[i])
    return CbfArrays(
        some=any(on),
        on=np.array(on, dtype=np.bool_),
        dt=sc.run.dt,
        ell=ell,
        gain=float(CbfQpLaw.gain),
        window=VELOCITY_WINDOW,
        st_dd=_f(st_dd),
        st_sg=_f(st_sg),
        ln_dd=_f(ln_dd),
        ln_share=_f(ln_share),
        ln_deaf=np.array(ln_deaf, dtype=np.bool_),
    )


def no_cbf(n: int) -> CbfArrays:
    """The CBF-QP law's constants of ``n`` agents none of which runs it."""
    e = _f([])
    off = np.zeros(n, dtype=np.bool_)
    return CbfArrays(False, off, 0.0, 1.0, 0.0, 0.0, e, e, e, e, np.zeros(0, dtype=np.bool_))


def no_safe(n: int) -> SafeArrays:
    """The safe law's constants of ``n`` agents none of which runs it."""
    return safe_arrays_of([False] * n, [], [], [], [], [], 0.0, SafeOptions())


def safe_arrays_of(
    on: list[bool],
    k: list[float],
    lam: list[float],
    st_d: list[float],
    ln_d: list[float],
    ln_mutual: list[bool],
    dt: float,
    o: SafeOptions,
) -> SafeArrays:
    return SafeArrays(
        some=any(on),
        on=np.array(on, dtype=np.bool_),
        k=_f(k),
        lam=_f(lam),
        dt=dt,
        st_d=_f(st_d),
        ln_d=_f(ln_d),
        ln_mutual=np.array(ln_mutual, dtype=np.bool_),
        clamp=o.clamp,
        gamma=o.gamma,
        margin=o.margin,
        escape=o.escape,
        escape_zone=o.escape_zone,
        escape_time=o.escape_time,
        escape_hold=o.escape_hold,
        one_way_margin=o.one_way_margin,
        closing_speed=o.closing_speed,
        escape_miss=o.escape_miss,
        stall=o.stall,
        stall_time=o.stall_time,
        stall_progress=o.stall_progress,
        circulate_time=o.circulate_time,
    )


def new_cbf_state(nl: int, room: int) -> dict[str, Any]:
    """State's cq_ fields for ``nl`` links and QPs of up to ``room`` rows."""
    f = np.float64
    return dict(
        cq_has=np.zeros(nl, dtype=np.bool_),
        cq_x=np.zeros(nl, dtype=f),
        cq_y=np.zeros(nl, dtype=f),
        cq_t=np.zeros(nl, dtype=f),
        cq_vx=np.zeros(nl, dtype=f),
        cq_vy=np.zeros(nl, dtype=f),
        cq_scr=np.zeros((6, room), dtype=f),
    )


def new_safe_state(n: int, nl: int) -> dict[str, Any]:
    """State's sf_ fields for ``n`` agents and ``nl`` links."""
    f = np.float64
    return dict(
        sf_p_t=np.full(n, math.nan, dtype=f),
        sf_p_e=np.zeros(n, dtype=f),
        sf_c_until=np.full(n, -math.inf, dtype=f),
        sf_c_side=np.ones(n, dtype=f),
        sf_c_has=np.zeros(n, dtype=np.bool_),
        sf_c_x=np.zeros(n, dtype=f),
        sf_c_y=np.zeros(n, dtype=f),
        sf_reverse=np.full(n, -1, dtype=np.int64),
        sf_e_until=np.full(n, -math.inf, dtype=f),
        sf_e_x=np.zeros(n, dtype=f),
        sf_e_y=np.zeros(n, dtype=f),
        sf_tr_has=np.zeros(nl, dtype=np.bool_),
        sf_tr_t=np.zeros(nl, dtype=f),
        sf_tr_x=np.zeros(nl, dtype=f),
        sf_tr_y=np.zeros(nl, dtype=f),
        sf_tr_vx=np.full(nl, math.nan, dtype=f),
        sf_tr_vy=np.full(nl, math.nan, dtype=f),
        sf_side=np.zeros(nl, dtype=f),
        sf_threat=np.zeros(nl, dtype=np.bool_),
    )


def scenario_arrays(sc: Scenario) -> ScenarioArrays:
    """``sc`` as the kernels read it."""
    params = [paper_params(sc, i) for i in sc.ids]
    law = law_arrays(params)
    radio = radio_arrays(sc)
    if not np.array_equal(np.diff(law.ln_off), np.bincount(radio.ln_i, minlength=len(sc.ids))):
        raise ValueError("the law's links are not the radio's")
    agents = sc.agents
    return ScenarioArrays(
        n=len(agents),
        dt=sc.run.dt,
        law=law,
        safe=safe_arrays(sc, params),
        cbf=cbf_arrays(sc, params),
        radio=radio,
        monitor=monitor_arrays(sc),
        x0=_f([a.start[0] for a in agents]),
        y0=_f([a.start[1] for a in agents]),
        th0=_f([a.start_heading() for a in agents]),
    )


def n_links(arrays: ScenarioArrays) -> int:
    """How many links the scenario allows (hearer <- heard)."""
    return int(arrays.law.ln_dd.shape[0])


def row_values(arrays: ScenarioArrays) -> int:
    """The values one row of the record's buffers holds."""
    m = arrays.monitor
    return int(9 * arrays.n + 3 * n_links(arrays) + NEAR_PER_AGENT * arrays.n + m.ob_a.shape[0])


def new_radio_state(
    arrays: ScenarioArrays,
    shadows: I64 | None = None,
    air_streams: I64 | None = None,
    steps: int = 0,
) -> RadioState:
    """The radio's state at the run's start: ``shadows`` the shadowing's
    :func:`shadow_streams`; ``air_streams`` the air's (:func:`air_streams`), and ``steps``
    the run's last step."""
    if shadows is None:
        shadows = np.zeros((0, 625), dtype=np.int64)
    if arrays.radio.sigma > 0.0 and len(shadows) != int(arrays.radio.ln_pair.max(initial=-1)) + 1:
        raise ValueError("shadowing needs a stream per pair of agents")
    nl = n_links(arrays)
    return RadioState(**_medium_state(nl, shadows), **_air_state(arrays, air_streams, steps))


def _medium_state(nl: int, shadows: I64) -> dict[str, Any]:
    """RadioState's medium part: ``nl`` links' counts, and the shadowing of ``shadows``'
    pairs (a stream each)."""
    f = np.float64
    npairs = shadows.shape[0]
    return {
        "blocked_los": np.zeros(nl, dtype=np.int64),
        "duplicated": np.zeros(nl, dtype=np.int64),
        "snr_sum": np.zeros(nl, dtype=f),
        "snr_n": np.zeros(nl, dtype=np.int64),
        "delay_sum": np.zeros(nl, dtype=f),
        "delay_n": np.zeros(nl, dtype=np.int64),
        "sh_mt": np.ascontiguousarray(shadows[:, :624]),
        "sh_mti": shadows[:, 624].copy(),
        "sh_x": np.zeros(npairs, dtype=f),
        "sh_k": np.full(npairs, -1, dtype=np.int64),
        "sh_ax": np.zeros(npairs, dtype=f),
        "sh_ay": np.zeros(npairs, dtype=f),
        "sh_bx": np.zeros(npairs, dtype=f),
        "sh_by": np.zeros(npairs, dtype=f),
    }


def _air_state(arrays: ScenarioArrays, streams: I64 | None, steps: int) -> dict[str, Any]:
    """RadioState's air part: nothing without it; else the radios' ``streams``
    (:func:`air_streams`), queues of up to ``queue`` (or ``steps`` + 2: no more can wait),
    and room for :data:`TX_PER_RADIO` broadcasts a radio on the air (the driver makes more)."""
    radio = arrays.radio
    n = arrays.n
    nl = n_links(arrays)
    fates = radio.air or radio.ber > 0.0
    on = radio.air
    if on and (streams is None or streams.shape[0] != n):
        raise ValueError("the air needs a stream per radio")
    if streams is None or not on:
        streams = np.zeros((0, 625), dtype=np.int64)
    na = n if on else 0
    ring = min(radio.qcap, steps + 2) if on else 0
    tx = TX_PER_RADIO * n + 16 if on else 0
    f = np.float64
    nn = n if on and radio.mac != MAC_NONE else 0
    return {
        "fates": np.zeros(nl if fates else 0, dtype=np.uint8),
        "collided": np.zeros(nl, dtype=np.int64),
        "corrupted": np.zeros(nl, dtype=np.int64),
        "queued_drop": np.zeros(nl, dtype=np.int64),
        "carry": np.zeros(nl if on else 0, dtype=np.bool_),
        "air_mt": np.ascontiguousarray(streams[:, :624]),
        "air_mti": streams[:, 624].copy(),
        "q_ready": np.zeros((na, ring), dtype=f),
        "q_k": np.zeros((na, ring), dtype=np.int64),
        "q_x": np.zeros((na, ring), dtype=f),
        "q_y": np.zeros((na, ring), dtype=f),
        "q_head": np.zeros(na, dtype=np.int64),
        "q_len": np.zeros(na, dtype=np.int64),
        "busy": np.zeros(na, dtype=f),
        "trying": np.zeros(na, dtype=np.bool_),
        "dropped": np.zeros(na, dtype=np.bool_),
        "tx_sender": np.zeros(tx, dtype=np.int64),
        "tx_k": np.zeros(tx, dtype=np.int64),
        "tx_x": np.zeros(tx, dtype=f),
        "tx_y": np.zeros(tx, dtype=f),
        "tx_start": np.zeros(tx, dtype=f),
        "tx_end": np.zeros(tx, dtype=f),
        "tx_settled": np.zeros(tx, dtype=np.bool_),
        "tx_len": np.zeros(1, dtype=np.int64),
        "st_idx": np.zeros(tx, dtype=np.int64),
        "tr_at": np.zeros(na + 1, dtype=f),
        "tr_seq": np.zeros(na + 1, dtype=np.int64),
        "tr_a": np.zeros(na + 1, dtype=np.int64),
        "tr_len": np.zeros(1, dtype=np.int64),
        "tr_seq_n": np.zeros(1, dtype=np.int64),
        "near": np.zeros((nn, nn), dtype=np.bool_),
    }


def air_streams(sc: Scenario) -> I64:
    """Every radio's world.air.air_stream, as :func:`link_streams` has a link's, in config
    order (none without the air)."""
    if not sc.links.air:
        return np.zeros((0, 625), dtype=np.int64)
    seed = sc.run.seed
    words = itertools.chain.from_iterable(air_stream(seed, i).getstate()[1] for i in sc.ids)
    return np.fromiter(words, dtype=np.int64, count=625 * len(sc.ids)).reshape(-1, 625)


#: the broadcasts on the air to make room for at first, per radio
TX_PER_RADIO = 8


def new_state(arrays: ScenarioArrays, parallel: bool, streams: I64 | None = None) -> State:
    """The state at the run's start (``parallel``: a scratch block per agent; ``streams``:
    the link model's :func:`link_streams`)."""
    n = arrays.n
    nl = n_links(arrays)
    if streams is None:
        streams = np.zeros((0, 625), dtype=np.int64)
    if arrays.radio.model and streams.shape[0] != nl:
        raise ValueError("the link model needs a stream per link")
    flight = IN_FLIGHT_PER_LINK * nl + 64 if arrays.radio.model else 0
    r = arrays.radio
    f = np.float64
    law = arrays.law
    width = int((np.diff(law.st_off) + np.diff(law.ln_off)).max()) if n else 1
    nbuf = np.zeros(max(1 << 16, 8 * nl) if arrays.radio.noise > 0.0 else 0, dtype=f)
    buckets = 1 << max(4, (2 * n).bit_length())  # a power of two, >= 2 n
    return State(
        px=arrays.x0.copy(),
        py=arrays.y0.copy(),
        pth=arrays.th0.copy(),
        cu=np.zeros(n, dtype=f),
        com=np.zeros(n, dtype=f),
        up=np.ones(nl, dtype=np.bool_),
        hx=np.zeros(nl, dtype=f),
        hy=np.zeros(nl, dtype=f),
        nbuf=nbuf,
        npos=np.full(1, nbuf.shape[0], dtype=np.int64),  # empty: refill first
        use=np.zeros(nl, dtype=np.bool_),
        mem_t=np.full(nl, math.nan, dtype=f),
        ln_age=np.zeros(nl, dtype=np.int64),
        age_sum=np.zeros(nl, dtype=np.int64),
        age_n=np.zeros(nl, dtype=np.int64),
        age_max=np.zeros(nl, dtype=np.int64),
        sent=np.zeros(nl, dtype=np.int64),
        delivered=np.zeros(nl, dtype=np.int64),
        lost=np.zeros(nl, dtype=np.int64),
        blocked=np.zeros(nl, dtype=np.int64),
        mt=np.ascontiguousarray(streams[:, :624]),
        mti=streams[:, 624].copy(),
        bad=np.zeros(streams.shape[0], dtype=np.bool_),
        pd_k=np.zeros(flight, dtype=np.int64),
        pd_n=np.zeros(flight, dtype=np.int64),
        pd_x=np.zeros(flight, dtype=f),
        pd_y=np.zeros(flight, dtype=f),
        pd_ks=np.zeros(flight, dtype=np.int64),
        pd_dup=np.zeros(flight, dtype=np.bool_),
        pd_len=np.zeros(1, dtype=np.int64),
        lstate=np.zeros(nl if r.model or r.faults or r.skewed else 0, dtype=np.int64),
        epoch=np.array([-1, NEVER], dtype=np.int64),
        tr_next=np.array([NEVER], dtype=np.int64),
        off=np.zeros(n, dtype=np.bool_),
        cut=np.zeros(nl, dtype=np.bool_),
        **new_safe_state(n if arrays.safe.some else 0, nl if arrays.safe.some else 0),
        **new_cbf_state(nl if arrays.cbf.some else 0, width + 6 if arrays.cbf.some else 0),
        prev_up=np.ones(nl, dtype=np.bool_),
        reached=np.zeros(n, dtype=np.bool_),
        mins=np.full(3, math.inf, dtype=f),
        viol_n=np.zeros(1, dtype=np.int64),
        viol_key=np.zeros(8 * n + 64, dtype=np.int64),
        viol_new=np.zeros(8 * n + 64, dtype=np.int64),
        viol_obstacles=np.zeros(arrays.monitor.ob_a.shape[0], dtype=np.bool_),
        viol_region=np.zeros(n, dtype=np.bool_),
        phi_prev=np.full(n, math.nan, dtype=f),
        t_prev=np.full(n, math.nan, dtype=f),
        prev_hx=np.zeros(nl, dtype=f),
        prev_hy=np.zeros(nl, dtype=f),
        prev_has=np.zeros(nl, dtype=np.bool_),
        scr=np.zeros((n if parallel else 1, 6, max(width, 1)), dtype=f),
        cell_x=np.zeros(n, dtype=np.int64),
        cell_y=np.zeros(n, dtype=np.int64),
        cell_b=np.zeros(n, dtype=np.int64),
        cell_start=np.zeros(buckets + 2, dtype=np.int64),
        cell_cur=np.zeros(buckets, dtype=np.int64),
        cell_order=np.zeros(n, dtype=np.int64),
        cell_par=np.zeros(7, dtype=np.int64),
        least=np.zeros(n, dtype=f),
        tmp_b=np.zeros(n, dtype=np.int64),
        tmp_c=np.zeros(n, dtype=f),
    )


def new_rows(arrays: ScenarioArrays, rows: int, rec: bool, near: int | None = None) -> Rows:
    """Row buffers of ``rows`` steps (the constraint values: one row unless ``rec``), with
    room for ``near`` near pairs (default: :data:`NEAR_PER_AGENT` per agent and row)."""
    n = arrays.n
    nl = n_links(arrays)
    m = arrays.monitor
    crow = rows if rec else 1
    cap = near if near is not None else NEAR_PER_AGENT * n * crow + 64
    f = np.float64
    return Rows(
        x=np.zeros((rows, n), dtype=f),
        y=np.zeros((rows, n), dtype=f),
        theta=np.zeros((rows, n), dtype=f),
        u=np.zeros((rows, n), dtype=f),
        omega=np.zeros((rows, n), dtype=f),
        V=np.zeros((rows, n), dtype=f),
        phi=np.zeros((rows, n), dtype=f),
        status=np.zeros((rows, n), dtype=np.int64),
        up=np.zeros((rows, nl), dtype=np.bool_),
        use=np.zeros((rows, nl), dtype=np.bool_),
        age=np.zeros((rows, nl), dtype=np.int64),
        least=np.zeros((crow, n), dtype=f),
        near_off=np.zeros(crow + 1, dtype=np.int64),
        near_a=np.zeros(cap, dtype=np.int64),
        near_b=np.zeros(cap, dtype=np.int64),
        near_v=np.zeros(cap, dtype=f),
        c_obstacles=np.zeros((crow, m.ob_a.shape[0]), dtype=f),
        c_region=np.zeros((crow, n), dtype=f),
    )
