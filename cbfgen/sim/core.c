/*
 * cbfgen's simulator core: the two-phase tick of docs/design.md section 2 over B trials of N cars.
 *
 * This file is the one implementation of the world's rules: leaders, the IDM of the humans
 * that drive by it, the lane-change rule (decide on the state at t, apply in car order with a
 * re-check), the motion (cars stop, never reverse) and the collision count. cbfgen builds it
 * once into its cache (cbfgen/sim/core.py) and calls it through ctypes; every per-car loop of a
 * step runs here, so a step costs a few calls from Python whatever the number of trials.
 *
 * Arrays are row-major (B, N): entry b * N + i is car i of trial b. A car whose kind is
 * CBF_ABSENT does not exist in that trial (trials of a batch may have fewer cars than N).
 * Positions are centres along the lane (m); the bumper gap to the leader is p_lead - p - ell.
 * With ring > 0 the road is a ring of that length: positions stay in [0, ring) (cbf_integrate
 * wraps them), and every "how far ahead along the road" is cbf_ahead's, which wraps across the
 * seam (the front-most car of a lane follows the rear-most one). A lone car in a lane of a ring
 * has no leader (free road): following its own tail at ring - ell would change its IDM by a
 * term (s* / (ring - ell))^2 that no road this core runs makes worth a self-leader.
 * ring = 0 is the straight road, computed by the same operations as before the ring existed.
 * Floating-point operations are written in the order of the formulas in docs/design.md section 2 and
 * must not be reassociated: build without -ffast-math, with -ffp-contract=off.
 */
#define _POSIX_C_SOURCE 200809L /* sigaction, for cbf_watch_interrupts */
#include <math.h>
#include <signal.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#define CBF_ROBOT 0
#define CBF_HUMAN 1
#define CBF_BACKGROUND 2
#define CBF_ABSENT (-1)

/* What the idm flag of a car (and the form of an IDM job) says: not driven by the core's IDM,
 * docs/design.md section 2's (the paper's) form, IDM's standard form, whose s* = s0 + max(0, v T + v dv /
 * root), or the paper's s* floored at 0, s* = max(0, s0 + v T + v dv / root) (no model declares it:
 * a cap that must not brake behind a leader pulling away, such as the flow planner's guard). */
#define CBF_IDM_NONE 0
#define CBF_IDM_PAPER 1
#define CBF_IDM_STANDARD 2
#define CBF_IDM_NONNEGATIVE 3

#include "core.h"

typedef int (*cbf_psi_function)(const double *x, const double *theta, double *psi);

/* How far `to` is ahead of `from` along the road: to - from on a straight road; on a ring,
 * wrapped into [0, ring) (positions are in [0, ring), so one correction suffices). */
static double cbf_ahead(const cbf_world *w, double from, double to) {
    double d = to - from;
    if (w->ring > 0.0) {
        if (d < 0.0) {
            d += w->ring;
        } else if (d >= w->ring) {
            d -= w->ring;
        }
    }
    return d;
}

static int cbf_before(const cbf_world *w, const double *p, const int *lane, const int *kind, int i, int j) {
    /* Does car i sort before car j: lane ascending, position descending, index ascending. */
    if (kind[i] == CBF_ABSENT || kind[j] == CBF_ABSENT) {
        return kind[j] == CBF_ABSENT && (kind[i] != CBF_ABSENT || i < j);
    }
    if (lane[i] != lane[j]) {
        return lane[i] < lane[j];
    }
    if (p[i] != p[j]) {
        return p[i] > p[j];
    }
    (void)w;
    return i < j;
}

/* Nearest cars ahead (p > p_i) and behind (p <= p_i) of car i in lane l, read off the sorted
 * order (valid for the state of the last cbf_observe); -1 where there is none. */
static void cbf_neighbours(const cbf_world *w, int b, int i, int l, int *front, int *back) {
    const int N = w->N;
    const int *order = w->order + (size_t)b * N;
    const int *start = w->lane_start + (size_t)b * (w->lanes + 2);
    const double *p = w->p + (size_t)b * N;
    int lo = start[l], hi = start[l + 1], k;
    const double pi = p[i];
    /* first position in the lane's segment with p <= p_i (the segment is p descending) */
    while (lo < hi) {
        const int mid = lo + (hi - lo) / 2;
        if (p[order[mid]] > pi) {
            lo = mid + 1;
        } else {
            hi = mid;
        }
    }
    *front = -1;
    for (k = lo - 1; k >= start[l]; --k) {
        if (order[k] != i) {
            *front = order[k];
            break;
        }
    }
    *back = -1;
    for (k = lo; k < start[l + 1]; ++k) {
        if (order[k] != i) {
            *back = order[k];
            break;
        }
    }
    if (w->ring > 0.0) {
        /* across the seam: ahead of the front-most car is the rear-most one, and behind the
         * rear-most the front-most */
        for (k = start[l + 1] - 1; *front < 0 && k >= start[l]; --k) {
            if (order[k] != i) {
                *front = order[k];
            }
        }
        for (k = start[l]; *back < 0 && k < start[l + 1]; ++k) {
            if (order[k] != i) {
                *back = order[k];
            }
        }
    }
}

/* The same by a scan of the current lanes (lanes may have changed since the last sort). */
static void cbf_neighbours_scan(const cbf_world *w, int b, int i, int l, int *front, int *back) {
    const int N = w->N;
    const double *p = w->p + (size_t)b * N;
    const int *lane = w->lane + (size_t)b * N;
    const int *kind = w->kind + (size_t)b * N;
    int j;
    double best_front = HUGE_VAL, best_back = HUGE_VAL;
    *front = -1;
    *back = -1;
    for (j = 0; j < N; ++j) {
        if (j == i || kind[j] == CBF_ABSENT || lane[j] != l) {
            continue;
        }
        if (w->ring > 0.0) {
            /* the nearest ahead (distance > 0) and the nearest behind (distance >= 0) along the
             * ring; with one other car in the lane it is both */
            const double ahead = cbf_ahead(w, p[i], p[j]), behind = cbf_ahead(w, p[j], p[i]);
            if (ahead > 0.0 && ahead < best_front) {
                *front = j;
                best_front = ahead;
            }
            if (behind < best_back) {
                *back = j;
                best_back = behind;
            }
            continue;
        }
        if (p[j] > p[i]) {
            if (*front < 0 || p[j] < p[*front]) {
                *front = j;
            }
        } else if (*back < 0 || p[j] > p[*back]) {
            *back = j;
        }
    }
}

static int cbf_safe(const cbf_world *w, int b, int i, int front, int back) {
    const double *p = w->p + (size_t)b * w->N;
    const double s_min = w->s_min[(size_t)b * w->N + i];
    return (front < 0 || cbf_ahead(w, p[i], p[front]) - s_min >= 0.0) &&
           (back < 0 || cbf_ahead(w, p[back], p[i]) - s_min >= 0.0);
}

/* Ctrl-C inside a long call (issue 23): while the caller watches (cbf_watch_interrupts(1), the
 * main thread of a process whose SIGINT raises KeyboardInterrupt), SIGINT sets this flag instead,
 * and the sort stops at its next check (cars in a valid order, not sorted) and cbf_observe
 * returns -1 at once, as cbf_decide (and so cbf_tick_decide) does within 16384 cars; cbf_watch_interrupts(0) puts the caller's handler back and says whether
 * SIGINT came, and the caller raises KeyboardInterrupt. */
static volatile sig_atomic_t cbf_interrupted = 0;
static struct sigaction cbf_previous;
static int cbf_watching = 0;

static void cbf_on_interrupt(int sig) {
    (void)sig;
    cbf_interrupted = 1;
}

int cbf_watch_interrupts(int on) {
    int hit;
    if (on) {
        struct sigaction ours;
        memset(&ours, 0, sizeof ours);
        ours.sa_handler = cbf_on_interrupt;
        sigemptyset(&ours.sa_mask);
        cbf_interrupted = 0;
        if (!cbf_watching && sigaction(SIGINT, &ours, &cbf_previous) == 0) {
            cbf_watching = 1;
        }
        return 0;
    }
    if (cbf_watching) {
        sigaction(SIGINT, &cbf_previous, NULL);
        cbf_watching = 0;
    }
    hit = cbf_interrupted;
    cbf_interrupted = 0;
    return hit;
}

/* Stable merge sort of order[0..n) by cbf_before, tmp[0..n) its work space: bottom-up, runs of
 * 1, 2, 4, ... merged, the left run's car first on ties (cbf_before is a total order on finite
 * positions -- lane, position, index -- so every correct sort gives the one order there is). */
static int cbf_merge_sort(const cbf_world *w, const double *p, const int *lane, const int *kind, int *order,
                          int *tmp, int n) {
    int width, stop = 0, *from = order, *to = tmp;
    for (width = 1; width < n && !stop; width *= 2) {
        int lo;
        for (lo = 0; lo < n; lo += 2 * width) {
            const int mid = lo + width < n ? lo + width : n, hi = lo + 2 * width < n ? lo + 2 * width : n;
            int i = lo, j = mid, k = lo;
            while (i < mid && j < hi) {
                to[k++] = cbf_before(w, p, lane, kind, from[j], from[i]) ? from[j++] : from[i++];
            }
            while (i < mid) {
                to[k++] = from[i++];
            }
            while (j < hi) {
                to[k++] = from[j++];
            }
        }
        {
            int *swap = from;
            from = to;
            to = swap;
        }
        stop = cbf_interrupted; /* between passes: `from` holds every car */
    }
    if (from != order) {
        memcpy(order, from, (size_t)n * sizeof *order);
    }
    return stop;
}

/* Sort order[0..N) by cbf_before: an insertion sort from the last order (nearly sorted from
 * step to step, so linear), which hands over to the merge sort once it has shifted more than a
 * few cars per car (the first sort, from car order: O(N^2) by insertion, issue 23). A NaN
 * position makes cbf_before no order at all, and the result then depends on the algorithm: a
 * trial with one keeps the insertion sort, as before. */
static int cbf_sort(const cbf_world *w, const double *p, const int *lane, const int *kind, int *order, int *tmp,
                    int N) {
    long long budget = 8LL * N + 64, shifts = 0;
    int k;
    for (k = 1; k < N; ++k) {
        const int car = order[k];
        int m = k - 1;
        while (m >= 0 && cbf_before(w, p, lane, kind, car, order[m])) {
            order[m + 1] = order[m];
            --m;
            ++shifts;
        }
        order[m + 1] = car;
        if (shifts > budget) { /* far from sorted: the rest in O(N log N), unless a position is NaN */
            int j, finite = 1;
            for (j = 0; j < N && finite; ++j) {
                finite = p[j] == p[j];
            }
            if (finite) {
                return cbf_merge_sort(w, p, lane, kind, order, tmp, N);
            }
            budget = (long long)N * N + 1; /* never again: insertion to the end, as before */
        }
        if ((k & 4095) == 0 && cbf_interrupted) {
            return 1; /* between cars: every car in order[] once */
        }
    }
    return 0;
}

/* Sort every trial's cars (cbf_sort: insertion from the last order, merge where it is far off; -1
 * at once when interrupted while watched, cbf_watch_interrupts),
 * then the lane segments, the leaders and the collisions (a pair of consecutive cars of one
 * lane with a bumper gap <= 0 counts once, when it starts touching). Returns the number of
 * trials whose leaders changed. */
int cbf_observe(cbf_world *w) {
    const int N = w->N, L = w->lanes;
    int b, changed = 0, total = 0;
    for (b = 0; b < w->B; ++b) {
        int *order = w->order + (size_t)b * N;
        int *start = w->lane_start + (size_t)b * (L + 2);
        int *leader = w->leader + (size_t)b * N;
        int *touching = w->touching + (size_t)b * N;
        int *new_pairs = w->new_pairs + (size_t)b * N;
        const double *p = w->p + (size_t)b * N;
        const int *lane = w->lane + (size_t)b * N;
        const int *kind = w->kind + (size_t)b * N;
        int *now = w->scratch + (size_t)b * N;
        int k, l, n_now = 0, n_new = 0, topo = 0;
        if (cbf_sort(w, p, lane, kind, order, now, N)) { /* `now` is free until the collisions below */
            return -1; /* interrupted (cbf_watch_interrupts) */
        }
        for (l = 0; l <= L + 1; ++l) {
            start[l] = 0;
        }
        /* lane_start[l] = first position whose lane is >= l (lanes 1..L; absent cars after) */
        k = 0;
        for (l = 1; l <= L + 1; ++l) {
            while (k < N && kind[order[k]] != CBF_ABSENT && lane[order[k]] < l) {
                ++k;
            }
            start[l] = k;
        }
        start[0] = 0;
        for (k = 0; k < N; ++k) {
            const int car = order[k];
            int lead = -1;
            if (kind[car] == CBF_ABSENT) {
                continue;
            }
            if (k > 0 && kind[order[k - 1]] != CBF_ABSENT && lane[order[k - 1]] == lane[car]) {
                lead = order[k - 1];
            } else if (w->ring > 0.0 && start[lane[car] + 1] - k >= 2) {
                lead = order[start[lane[car] + 1] - 1]; /* the front-most car follows the rear-most */
            }
            if (lead >= 0 && cbf_ahead(w, p[car], p[lead]) - w->ell <= 0.0) {
                const int lo = lead < car ? lead : car, hi = lead < car ? car : lead, code = lo * N + hi;
                int m, dup = 0;
                for (m = 0; m < n_now; ++m) { /* two cars on a tiny ring touch at both ends */
                    dup |= now[m] == code;
                }
                if (!dup) {
                    now[n_now++] = code;
                }
            }
            if (leader[car] != lead) {
                topo = 1;
                leader[car] = lead;
            }
        }
        /* pairs that were not touching before, in (first, second) order */
        for (k = 0; k < n_now; ++k) {
            int seen = 0, m;
            for (m = 0; m < w->n_touching[b]; ++m) {
                if (touching[m] == now[k]) {
                    seen = 1;
                    break;
                }
            }
            if (!seen) {
                int q = n_new++;
                while (q > 0 && new_pairs[q - 1] > now[k]) {
                    new_pairs[q] = new_pairs[q - 1];
                    --q;
                }
                new_pairs[q] = now[k];
            }
        }
        for (k = 0; k < n_now; ++k) {
            touching[k] = now[k];
        }
        w->n_touching[b] = n_now;
        w->n_new[b] = n_new;
        w->topology[b] = topo;
        changed += topo;
        total += n_new;
    }
    w->events = total;
    return changed;
}

/* x^delta; delta = 4 (every IDM here) as two squarings, which is also what numpy computes. */
static double cbf_power(double x, double delta) {
    if (delta == 4.0) {
        x = x * x;
        return x * x;
    }
    return pow(x, delta);
}

/* docs/design.md section 2's IDM: a_max (1 - (v/v0)^delta) - a_max (s_star / s)^2 behind a leader, in the
 * form of a CBF_IDM_* code: CBF_IDM_STANDARD's s_star is s0 where v T + v dv / root < 0, and
 * CBF_IDM_NONNEGATIVE's is 0 where the paper's is negative. */
static double cbf_idm_value(double v, double v0, double T, double s0, double a_max, double root, double delta,
                            int form, int has_leader, double gap, double v_lead) {
    const double free_road = a_max * (1.0 - cbf_power(v / v0, delta));
    double s_star, q;
    if (!has_leader) {
        return free_road;
    }
    s_star = s0 + v * T + v * (v - v_lead) / root;
    if (form == CBF_IDM_STANDARD && v * T + v * (v - v_lead) / root < 0.0) {
        s_star = s0;
    } else if (form == CBF_IDM_NONNEGATIVE && s_star < 0.0) {
        s_star = 0.0;
    }
    q = s_star / gap;
    return free_road - a_max * (q * q);
}

/* f of every human with an idm flag, in its form, on the leaders of the last cbf_observe. */
void cbf_human_idm(cbf_world *w) {
    const int N = w->N;
    int b, i;
    for (b = 0; b < w->B; ++b) {
        const size_t o = (size_t)b * N;
        for (i = 0; i < N; ++i) {
            const size_t e = o + i;
            const int j = w->leader[e];
            if (!w->idm[e]) {
                continue;
            }
            w->f[e] = cbf_idm_value(w->v[e], w->v0[e], w->T[e], w->s0[e], w->a_max[e], w->root[e], w->delta[e],
                                    w->idm[e], j >= 0,
                                    j >= 0 ? cbf_ahead(w, w->p[e], w->p[o + j]) - w->ell : 0.0,
                                    j >= 0 ? w->v[o + j] : 0.0);
        }
    }
}

/* One cbf_idm_job on the leaders of the last cbf_observe (NaN stays NaN when clipping): the
 * robots' nominal driver within their limits. */
void cbf_idm_cars(const cbf_world *w, const cbf_idm_job *job) {
    const int N = w->N, M = job->M;
    int b, m;
    for (b = 0; b < w->B; ++b) {
        const size_t o = (size_t)b * N;
        for (m = 0; m < M; ++m) {
            const size_t e = (size_t)b * M + m;
            const int i = job->cars[e];
            int j;
            double value;
            if (i < 0) {
                continue;
            }
            j = w->leader[o + i];
            value = cbf_idm_value(w->v[o + i], job->v0[e], job->T[e], job->s0[e], job->a_max[e], job->root[e],
                                  job->delta, job->form, j >= 0,
                                  j >= 0 ? cbf_ahead(w, w->p[o + i], w->p[o + j]) - w->ell : 0.0,
                                  j >= 0 ? w->v[o + j] : 0.0);
            /* comparisons, not fmin/fmax, so that NaN passes through as in numpy's clip */
            value = value < job->lo ? job->lo : value;
            job->out[e] = value > job->hi ? job->hi : value;
        }
    }
}

/* Phase 1 of the lane changes: every human decides on the state at t (the order of the last
 * cbf_observe). With the incentive it moves to a side where z^S and z^I hold, the larger
 * incentive winning; without it only a human with a target moves, toward it, when z^S holds.
 * Returns the number of proposals. */
int cbf_decide(cbf_world *w, double t) {
    const int N = w->N;
    int b, i, count = 0;
    for (b = 0; b < w->B; ++b) {
        const size_t o = (size_t)b * N;
        for (i = 0; i < N; ++i) {
            const size_t e = o + i;
            const int lane = w->lane[e];
            int front, back, side, best = 0;
            double best_gain = -HUGE_VAL;
            if ((i & 16383) == 16383 && cbf_interrupted) {
                return -1; /* interrupted while watched (cbf_watch_interrupts): the step is abandoned */
            }
            w->proposal[e] = 0;
            if (w->lanes < 2 || w->kind[e] != CBF_HUMAN || t - w->last_change[e] < w->lc_interval - 1e-9) {
                continue;
            }
            if (w->incentive) {
                for (side = -1; side <= 1; side += 2) {
                    const int next = lane + side;
                    double gain;
                    if (next < 1 || next > w->lanes) {
                        continue;
                    }
                    cbf_neighbours(w, b, i, next, &front, &back);
                    if (!cbf_safe(w, b, i, front, back)) {
                        continue;
                    }
                    gain = (front < 0 ? w->v0[e] : w->v[o + front]) - w->v[e] - w->dv_th[e];
                    if (gain >= 0.0 && gain > best_gain) {
                        best = next;
                        best_gain = gain;
                    }
                }
            } else if (w->target[e] != 0 && w->target[e] != lane) {
                const int next = lane + (w->target[e] > lane ? 1 : -1);
                cbf_neighbours(w, b, i, next, &front, &back);
                if (cbf_safe(w, b, i, front, back)) {
                    best = next;
                }
            }
            if (best) {
                w->proposal[e] = best;
                ++count;
            }
        }
    }
    return count;
}

/* Apply the proposals in car order; one no longer safe after those already applied is dropped
 * (two humans never swap into each other). Returns the number applied. */
int cbf_apply(cbf_world *w, double t) {
    const int N = w->N;
    int b, i, count = 0;
    for (b = 0; b < w->B; ++b) {
        const size_t o = (size_t)b * N;
        for (i = 0; i < N; ++i) {
            const size_t e = o + i;
            int front, back;
            w->changed[e] = 0;
            if (!w->proposal[e]) {
                continue;
            }
            cbf_neighbours_scan(w, b, i, w->proposal[e], &front, &back);
            if (cbf_safe(w, b, i, front, back)) {
                w->changed[e] = w->lane[e];
                w->lane[e] = w->proposal[e];
                w->last_change[e] = t;
                ++count;
            }
        }
    }
    return count;
}

/* Phase 2's motion: p += v dt + acc dt^2 / 2, v += acc dt, a = acc, where a car that would
 * reverse within the step stops instead. Returns the number of cars whose state is not finite
 * afterwards (the caller names them). */
int cbf_integrate(cbf_world *w) {
    const size_t n = (size_t)w->B * w->N;
    const double dt = w->dt;
    size_t e;
    int bad = 0;
    for (e = 0; e < n; ++e) {
        double ai = w->acc[e];
        const double vi = w->v[e];
        if (w->kind[e] == CBF_ABSENT) {
            continue;
        }
        if (vi + ai * dt < 0.0) {
            ai = -vi / dt;
        }
        w->p[e] = w->p[e] + vi * dt + 0.5 * ai * dt * dt;
        if (w->ring > 0.0 && w->p[e] >= w->ring) { /* through the seam: re-enter at the start */
            w->p[e] -= w->ring;
        }
        w->v[e] = vi + ai * dt;
        w->a[e] = ai;
        bad += !(isfinite(w->p[e]) && isfinite(w->v[e]));
    }
    return bad;
}

/* x of the generated code, (B, 3N): p, v, a of every car in car order. */
void cbf_state_vector(const cbf_world *w, double *x) {
    const size_t n = (size_t)w->B * w->N;
    size_t e;
    for (e = 0; e < n; ++e) {
        x[3 * e] = w->p[e];
        x[3 * e + 1] = w->v[e];
        x[3 * e + 2] = w->a[e];
    }
}

/* IDM for n arbitrary cars (parameters per car; a NaN gap means no leader; form: a CBF_IDM_*
 * code): the same formula for callers outside a world, such as a study's check of its
 * initial states. */
void cbf_idm_array(int n, const double *v, const double *v0, const double *T, const double *s0,
                   const double *a_max, const double *root, double delta, const double *gap,
                   const double *v_lead, int form, double *out) {
    int k;
    for (k = 0; k < n; ++k) {
        const int has = !isnan(gap[k]);
        out[k] = cbf_idm_value(v[k], v0[k], T[k], s0[k], a_max[k], root[k], delta, form, has,
                               has ? gap[k] : 0.0, has ? v_lead[k] : 0.0);
    }
}

/* Phase 1's accelerations of step k: the humans' f (logged as their intended acceleration, in log
 * row k), the robots' u (w->u, (B, R)), 0 for background cars, plus the noise ((B, W), may be NULL)
 * on the noisy cars. */
void cbf_compose(cbf_world *w, int k, const double *noise) {
    const double *u = w->u;
    const int N = w->N;
    const size_t row = (size_t)k * w->B * N;
    int b, i;
    for (b = 0; b < w->B; ++b) {
        const size_t o = (size_t)b * N;
        for (i = 0; i < N; ++i) {
            if (w->kind[o + i] == CBF_HUMAN) {
                w->acc[o + i] = w->f[o + i];
                if (w->log_f != NULL) {
                    w->log_f[row + o + i] = w->f[o + i];
                }
            } else {
                w->acc[o + i] = 0.0;
            }
        }
        /* A bound robot slot that holds no robot in this trial (a batch whose trials have their
         * robots in different slots binds every slot, as the flow study does) keeps its f or 0,
         * and a robot is never noisy: the noise of such a batch is 0 in its other slots. */
        for (i = 0; i < w->R; ++i) {
            if (w->kind[o + w->robots[i]] == CBF_ROBOT) {
                w->acc[o + w->robots[i]] = u[(size_t)b * w->R + i];
            }
        }
        if (noise != NULL) {
            for (i = 0; i < w->W; ++i) {
                if (w->kind[o + w->noise_cars[i]] != CBF_ROBOT) {
                    w->acc[o + w->noise_cars[i]] += noise[(size_t)b * w->W + i];
                }
            }
        }
    }
}

/* Log the state as row k (p, v, a, lane) and fill x. */
void cbf_record(cbf_world *w, int k) {
    const size_t n = (size_t)w->B * w->N, row = (size_t)k * n;
    size_t e;
    for (e = 0; e < n; ++e) {
        w->log_p[row + e] = w->p[e];
        w->log_v[row + e] = w->v[e];
        w->log_a[row + e] = w->a[e];
        w->log_lane[row + e] = (double)w->lane[e];
    }
    cbf_state_vector(w, w->x);
}

/* psi of every trial at the state of row k (x filled by cbf_record) into the log, NaN where its
 * code cannot evaluate the state; holds[b] = 1 where the trial is not yet met and every psi >= 0.
 * Returns the number of such trials (-1 when psi_fn is not bound). */
int cbf_check(cbf_world *w, int k) {
    const int nc = w->nc;
    int b, i, count = 0;
    if (w->psi_fn == NULL) {
        return -1;
    }
    for (b = 0; b < w->B; ++b) {
        double *psi = w->log_psi + ((size_t)k * w->B + b) * nc;
        const cbf_psi_function fn = (cbf_psi_function)w->psi_fn[b];
        int ok = fn != NULL && fn(w->x + (size_t)b * 3 * w->N, (const double *)w->psi_theta[b], psi) == 0;
        if (!ok) {
            for (i = 0; i < nc; ++i) {
                psi[i] = NAN;
            }
        }
        for (i = 0; ok && i < nc; ++i) {
            ok = psi[i] >= 0.0;
        }
        w->holds[b] = ok && !w->met[b];
        count += w->holds[b];
    }
    return count;
}

/* Phase 1 of step k for the core's part, in one call: f of the IDM humans on the state at t, the
 * IDM jobs of the world (the robots' nominal drivers) and, when decide is set, the humans' lane-change proposals (returns their number, else 0). The
 * caller then fills f of the other humans and the robots' u. */
int cbf_tick_decide(cbf_world *w, double t, int decide) {
    int j;
    cbf_human_idm(w);
    for (j = 0; j < w->n_jobs; ++j) {
        cbf_idm_cars(w, &w->jobs[j]);
    }
    return decide ? cbf_decide(w, t) : 0;
}

/* Phase 2 of step k for the built-in engine, in one call: compose the accelerations (with the
 * noise at `noise`, or none), apply the proposals at t_next when `apply` is set, move, observe
 * the new state and record it as row k + 1. out[0]: lane changes applied, out[1]: cars whose
 * state is not finite, out[2]: trials whose leaders changed, out[3]: new touching pairs. With
 * check set (and the leaders unchanged, so that every trial's psi_fn is still its topology's),
 * also cbf_check of row k + 1 into out[4]; otherwise out[4] = -1 and the caller checks. */
void cbf_tick_step(cbf_world *w, int k, const double *noise, double t_next, int apply, int check, int *out) {
    cbf_compose(w, k, noise);
    out[0] = apply ? cbf_apply(w, t_next) : 0;
    out[1] = cbf_integrate(w);
    out[2] = cbf_observe(w);
    out[3] = w->events;
    cbf_record(w, k + 1);
    out[4] = check && out[2] == 0 && out[1] == 0 ? cbf_check(w, k + 1) : -1;
}

/* ---- The wave metrics (cbfgen/traffic/waves.py names the slots and owns the definitions) ---- */

enum {
    CBF_W_SAMPLES, CBF_W_CAR_SAMPLES, CBF_W_SUM, CBF_W_SUMSQ, CBF_W_ACROSS, CBF_W_MIN_V, CBF_W_STOPPED,
    CBF_W_MIN_GAP, CBF_W_ONSETS, CBF_W_DISTANCE, CBF_W_ENERGY, CBF_W_JERK, CBF_W_JERK_APPLIED,
    CBF_W_JERK_TERMS, CBF_W_SLOTS
};

/* The power at the wheels, P = v (c[0] a + c[1] + c[2] v^2) (waves.py's coefficients). */
static double cbf_wheel_power(double v, double a, const double *c) {
    return v * (c[0] * a + c[1] + c[2] * v * v);
}

void cbf_tractive_power(int n, const double *v, const double *a, const double *c, double *out) {
    int i;
    for (i = 0; i < n; ++i)
        out[i] = cbf_wheel_power(v[i], a[i], c);
}

/* One measured step of one trial's wave metrics, added into acc[CBF_W_SLOTS]: the n cars' speeds v,
 * applied accelerations a, intended ones f (only the humans' are read), positions p and leaders
 * (-1: none) after the step; the nh humans' indices; the ring (0: none; a leader behind is one ring
 * ahead), the car length, dt, the power coefficients c and the thresholds (hard brake below lim[0]
 * m/s^2, stopped below lim[1] m/s). a_prev (n) and f_prev (nh) hold the step before, when have_a
 * and have_f say so, and are overwritten with this step's. Returns the across-car sd of v
 * (population, two passes, as numpy's std). One pass over the cars. */
static double cbf_wave_trial(int n, const double *v, const double *a, const double *f, const double *p,
                             const int *leader, int nh, const int *humans, double ring, double ell, double dt,
                             const double *c, const double *lim, int have_a, int have_f, double *a_prev,
                             double *f_prev, double *acc) {
    double sum = 0.0, sumsq = 0.0, dev = 0.0, min_v = acc[CBF_W_MIN_V], min_gap = acc[CBF_W_MIN_GAP];
    double energy = 0.0, jerk = 0.0, applied = 0.0, mean, sd;
    long stopped = 0, onsets = 0;
    int i, j;
    if (have_a && have_f) {  /* the humans' jerks need the step before: read a_prev before it moves on */
        for (j = 0; j < nh; ++j) {
            const int h = humans[j];
            jerk += fabs(f[h] - f_prev[j]);
            applied += fabs(a[h] - a_prev[h]);
        }
        acc[CBF_W_JERK] += jerk / dt;
        acc[CBF_W_JERK_APPLIED] += applied / dt;
        acc[CBF_W_JERK_TERMS] += nh;
    }
    for (j = 0; j < nh; ++j)
        f_prev[j] = f[humans[j]];
    for (i = 0; i < n; ++i) {
        const double vi = v[i], ai = a[i], power = cbf_wheel_power(vi, ai, c);
        sum += vi;
        sumsq += vi * vi;
        if (vi < min_v)
            min_v = vi;
        stopped += vi < lim[1];
        onsets += ai < lim[0] && (!have_a || a_prev[i] >= lim[0]);
        if (power > 0.0)
            energy += power;
        if (leader[i] >= 0) {
            double ahead = p[leader[i]] - p[i];
            if (ring > 0.0 && ahead < 0.0)
                ahead += ring;
            if (ahead - ell < min_gap)
                min_gap = ahead - ell;
        }
        a_prev[i] = ai;
    }
    mean = n > 0 ? sum / n : 0.0;
    for (i = 0; i < n; ++i)
        dev += (v[i] - mean) * (v[i] - mean);
    sd = n > 0 ? sqrt(dev / n) : 0.0;
    acc[CBF_W_SAMPLES] += 1.0;
    acc[CBF_W_CAR_SAMPLES] += n;
    acc[CBF_W_SUM] += sum;
    acc[CBF_W_SUMSQ] += sumsq;
    acc[CBF_W_ACROSS] += sd;
    acc[CBF_W_MIN_V] = min_v;
    acc[CBF_W_STOPPED] += (double)stopped;
    acc[CBF_W_MIN_GAP] = min_gap;
    acc[CBF_W_ONSETS] += (double)onsets;
    acc[CBF_W_DISTANCE] += sum * dt;
    acc[CBF_W_ENERGY] += energy * dt;
    return sd;
}

/* One measured step of the wave metrics of B trials in lockstep (cbfgen traffic calls this every
 * step): cbf_wave_trial on each trial's rows, the (B, n) arrays v, a, f, p, leader, the (B, nh)
 * humans (indices within the trial), a_prev (B, n), f_prev (B, nh), acc (B, CBF_W_SLOTS); each
 * trial's across-car sd into sd[b]. Trials are independent: a trial's numbers do not depend on the
 * others in its batch. */
void cbf_wave_step(int B, int n, const double *v, const double *a, const double *f, const double *p,
                   const int *leader, int nh, const int *humans, double ring, double ell, double dt,
                   const double *c, const double *lim, int have_a, int have_f, double *a_prev,
                   double *f_prev, double *acc, double *sd) {
    int b;
    for (b = 0; b < B; ++b) {
        const size_t o = (size_t)b * n, h = (size_t)b * nh;
        sd[b] = cbf_wave_trial(n, v + o, a + o, f + o, p + o, leader + o, nh, humans + h, ring, ell, dt, c, lim,
                               have_a, have_f, a_prev + o, f_prev + h, acc + (size_t)b * CBF_W_SLOTS);
    }
}
