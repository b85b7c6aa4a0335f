/*
 * Scenario M1 in plain C: the generated controller (m1_control) drives the two robots, the two
 * humans follow their leaders with IDM, and the program prints when the merge of H2 between R1
 * and H1 becomes possible (both constraints psi >= 0: the lane-change safety of docs/design.md §2).
 *
 * Build with CMake from the generated folder alone (see CMakeLists.txt), or by hand:
 *   cc -std=c99 -I generated/m1 examples/c_controller/main.c generated/m1/m1.c -lm -o m1_merge
 */
#include <math.h>
#include <stdio.h>

#include "m1.h"

/* The normal IDM driver of docs/design.md §6 (what the objective's theta defaults describe). */
static double idm(double v, double gap, double v_lead) {
    const double v0 = 35.0, T = 1.5, s0 = 2.0, a_max = 1.4, b_max = 2.0;
    const double s_star = s0 + v * T + v * (v - v_lead) / (2.0 * sqrt(a_max * b_max));
    const double r = v / v0;
    return a_max * (1.0 - r * r * r * r - (s_star / gap) * (s_star / gap));
}

int main(void) {
    /* p (m), v (m/s), a (m/s^2) of R1, H1, R2, H2: objectives/m1.py's initial state. */
    double p[4] = {0.0, -74.3, -5.0, -79.3}, v[4] = {30.0, 30.0, 30.0, 30.0}, a[4] = {0.0, 0.0, 0.0, 0.0};
    const double ell = 5.0, horizon = 30.0;
    double x[M1_NX], u[M1_NU], psi[M1_NC];
    int step, relaxed = 0, car;
    m1_info info;
    for (step = 0; step * M1_DT < horizon; ++step) {
        double acc[4];
        const double t = step * M1_DT;
        for (car = 0; car < 4; ++car) { /* x: p, v, a of every car, in declaration order */
            x[3 * car] = p[car];
            x[3 * car + 1] = v[car];
            x[3 * car + 2] = a[car];
        }
        if (m1_psi(x, NULL, psi) == M1_OK && psi[M1_C_FRONT] >= 0.0 && psi[M1_C_BACK] >= 0.0) {
            printf("merge possible at t = %.2f s (front %.2f m, back %.2f m); relaxed QP in %d of %d steps\n",
                t, psi[M1_C_FRONT], psi[M1_C_BACK], relaxed, step);
            return 0;
        }
        switch (m1_control(x, NULL, NULL, u, &info)) {
        case M1_SOLVED:
            break;
        case M1_RELAXED:
            ++relaxed;
            break;
        case M1_FALLBACK:
            fprintf(stderr, "t = %.2f s: no QP solution, nominal control used\n", t);
            break;
        default:
            fprintf(stderr, "t = %.2f s: the state cannot be evaluated\n", t);
            return 1;
        }
        acc[0] = u[M1_U_R1];
        acc[2] = u[M1_U_R2];
        acc[1] = idm(v[1], p[0] - p[1] - ell, v[0]); /* H1 follows R1 */
        acc[3] = idm(v[3], p[2] - p[3] - ell, v[2]); /* H2 follows R2 */
        for (car = 0; car < 4; ++car) { /* the same step as cbfgen's simulator */
            if (v[car] + acc[car] * M1_DT < 0.0) {
                acc[car] = -v[car] / M1_DT;
            }
            p[car] += v[car] * M1_DT + 0.5 * acc[car] * M1_DT * M1_DT;
            v[car] += acc[car] * M1_DT;
            a[car] = acc[car];
        }
    }
    printf("no merge within %.0f s\n", horizon);
    return 2;
}
