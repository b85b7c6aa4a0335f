/*
 * Call the generated C from your own program: no cbfgen, no allocation, just libm.
 *
 *   cc -std=c99 -Wall -I generated/m1 examples/call_c/main.c generated/m1/m1.c -lm -o m1_demo
 *   ./m1_demo
 */
#include <stdio.h>

#include "m1.h"

int main(void) {
    double x[M1_NX] = {0};
    double theta[M1_NP] = M1_THETA_DEFAULTS;
    double A[M1_NC * M1_NU], b[M1_NC], psi[M1_NC];
    int row, col, status;

    /* The state by name, through the index macros. */
    x[M1_X_P_R1] = 0.0;   x[M1_X_V_R1] = 30.0;
    x[M1_X_P_H1] = -30.0; x[M1_X_V_H1] = 30.0;
    x[M1_X_P_R2] = -5.0;  x[M1_X_V_R2] = 30.0;
    x[M1_X_P_H2] = -35.0; x[M1_X_V_H2] = 30.0;
    theta[M1_THETA_S_MIN] = 10.0;

    status = m1_qp_setup(x, theta, A, b);
    if (status != M1_OK) {
        fprintf(stderr, "m1_qp_setup failed with status %d\n", status);
        return 1;
    }
    m1_psi(x, theta, psi);
    for (row = 0; row < M1_NC; ++row) {
        printf("row %d:", row);
        for (col = 0; col < M1_NU; ++col) {
            printf(" %+.6f u%d", A[row * M1_NU + col], col);
        }
        printf(" >= %+.6f   (psi = %+.3f)\n", b[row], psi[row]);
    }
    return 0;
}
