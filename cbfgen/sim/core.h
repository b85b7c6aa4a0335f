/*
 * The structs through which cbfgen's simulator core (core.c) is driven: cbf_world, the state of B
 * trials of N cars and the pointers to every array of a step, and cbf_idm_job, the IDM of chosen
 * cars (the robots' nominal drivers).
 *
 * core.c includes this file, and cbfgen/sim/core.py generates its ctypes Structures from it
 * (cbfgen/sim/core_struct.py: a strict parser of exactly the declaration forms used here: int,
 * double and uintptr_t members, const qualifiers, pointers, comma-separated declarators and
 * struct pointers; it refuses anything else). tests/sim/test_core_struct.py compares the ctypes
 * layout with the C compiler's sizeof and offsetof of every member. Change a struct here and
 * both sides follow.
 */
#ifndef CBFGEN_SIM_CORE_H
#define CBFGEN_SIM_CORE_H

#include <stdint.h>

typedef struct {
    int B, N, lanes;
    double ell;          /* car length, m */
    double dt;           /* s */
    double lc_interval;  /* a human changes lanes at most once per this interval, s */
    int incentive;       /* 1: z^S and z^I decide; 0: only humans with a target move, toward it */
    /* per (trial, car), constant during a run */
    const int *kind;
    const int *idm;      /* CBF_IDM_PAPER or _STANDARD: a human the core drives by IDM, in that form;
                          * CBF_IDM_NONE: the caller gives its f */
    const double *v0, *T, *s0, *a_max, *root, *delta; /* root = 2 sqrt(a_max b_max) */
    const double *s_min, *dv_th;
    const int *target;   /* incentive off: the lane a human moves toward, 0 none */
    /* state */
    double *p, *v, *a, *last_change;
    int *lane;
    /* derived, written by the core */
    int *order;          /* (B, N): cars by lane, then front to back (ties: car order); absent last */
    int *lane_start;     /* (B, lanes + 2): lane l's cars are order[lane_start[l] .. lane_start[l+1]) */
    int *leader;         /* (B, N): nearest car ahead in the lane, -1 none */
    int *topology;       /* (B): 1 when the last cbf_observe changed a leader */
    double *f;           /* (B, N): IDM acceleration of the idm humans (others untouched) */
    double *acc;         /* (B, N): the accelerations the step applies (filled by the caller) */
    int *proposal;       /* (B, N): lane a human decided to move to, 0 none */
    int *changed;        /* (B, N): the lane a car left in the last cbf_apply, 0 none */
    int *touching;       /* (B, N): pairs touching after the last observe, as i * N + j, i < j */
    int *n_touching;     /* (B) */
    int *new_pairs;      /* (B, N): pairs that started touching in the last observe */
    int *n_new;          /* (B) */
    int *scratch;        /* (B, N): work space */
    int events;          /* new touching pairs in all trials in the last cbf_observe */
    /* for cbf_compose and cbf_record (a run's loop; NULL where unused) */
    int R;               /* robots per trial */
    const int *robots;   /* (R): their car indices */
    int W;               /* noisy cars per trial */
    const int *noise_cars; /* (W): their car indices (humans, then background cars if noisy) */
    double *x;           /* (B, 3N): the generated code's state vector */
    const double *u;     /* (B, R): the robots' accelerations of the step */
    double *log_p, *log_v, *log_a, *log_lane, *log_f; /* (steps + 1, B, N) */
    int n_jobs;          /* IDM of chosen cars that every cbf_tick_decide computes (the robots' */
    const struct cbf_idm_job *jobs; /* nominal drivers): n_jobs of them, NULL when none */
    /* for cbf_check: each trial's generated <name>_psi (its current topology's); psi_fn NULL when
     * the caller evaluates psi itself (the Python backend) */
    int nc;                       /* constraints */
    const uintptr_t *psi_fn;      /* (B): addresses of int fn(const double *x, const double *theta, double *psi) */
    const uintptr_t *psi_theta;   /* (B): addresses of each trial's theta */
    double *log_psi;              /* (steps + 1, B, nc) */
    const int *met;               /* (B): 1 once the trial's objective was met (no more checks) */
    int *holds;                   /* (B): 1 when not met and every psi >= 0 at the last check */
    double ring;                  /* road length of a ring road (m), 0: a straight road */
} cbf_world;

/* IDM for M chosen cars per trial with their own parameters ((B, M) arrays; cars[b * M + m] is
 * the car, -1 to skip), behind their leaders, clipped to [lo, hi], into out (B, M). */
typedef struct cbf_idm_job {
    int M;
    const int *cars;
    const double *v0, *T, *s0, *a_max, *root;
    double delta, lo, hi;
    double *out;
    int form;            /* a CBF_IDM_* code other than CBF_IDM_NONE (core.c) */
} cbf_idm_job;

#endif /* CBFGEN_SIM_CORE_H */
