/* pneuleg_ctrl.h: the energy-PD controller of the pneumatic leg (MODEL.md, paper eq. 9-16),
 * portable C99, for the rig's TI TMS320F2812.
 *
 * Per period Tc, from the measured position z [m] and GAUGE pressures p1 p2 [Pa]:
 *     E1 = p1 A (s - z + z10) / (k - 1)          E2 = p2 A (z + z20) / (k - 1)
 *     dEi = Eid - Ei   (Eid: the same at zd, pid, plus the offset DEi, eq. 16)
 *     dEi = 0 if |dEi| <= DBi   (DBi: a dead band below the sensors' resolution; 0: none)
 *     ui = u0 + Kpi dEi + Kdi (dEi - dEi_prev) / Tc,   clipped to 0..10 V
 * the derivative being 0 at the first sample. The constants come from the generated header
 * pneuleg_gains.h (`pneuleg export GAINS.json --format c-header`).
 *
 * Two implementations:
 *  - floating point, pneuleg_ctrl_init / pneuleg_ctrl_step, in pneuleg_real_t: double unless
 *    PNEULEG_REAL_FLOAT is defined (on the C28x compiler double is 32-bit anyway);
 *  - fixed point, pneuleg_ctrl_q_init / pneuleg_ctrl_q_step, the arithmetic of TI's IQmath
 *    (int32 Q numbers, multiplies as ((int64) a * b) >> shift, truncating), in the Q formats the
 *    header states; pneuleg_ctrl_q_step_f wraps it for float inputs and outputs.
 */
#ifndef PNEULEG_CTRL_H
#define PNEULEG_CTRL_H

#include <stdint.h>

#include "pneuleg_gains.h"

#ifdef PNEULEG_REAL_FLOAT
typedef float pneuleg_real_t;
#else
typedef double pneuleg_real_t;
#endif

/* Floating-point controller state. */
typedef struct {
    pneuleg_real_t E1d, E2d; /* set-point energies incl. offsets [J] */
    pneuleg_real_t e1, e2;   /* previous energy errors [J] */
    int started;             /* a previous sample exists */
} pneuleg_ctrl_t;

void pneuleg_ctrl_init(pneuleg_ctrl_t *c);
/* One period: position z_m [m], gauge pressures p1_Pa p2_Pa [Pa] -> commands [V]. */
void pneuleg_ctrl_step(pneuleg_ctrl_t *c, float z_m, float p1_Pa, float p2_Pa, float *u1_V,
                       float *u2_V);
/* The same with double inputs and outputs (tests, host tools). */
void pneuleg_ctrl_step_d(pneuleg_ctrl_t *c, double z_m, double p1_Pa, double p2_Pa, double *u1_V,
                         double *u2_V);

/* Fixed-point controller state (Q formats: PNEULEG_Q_PH, PNEULEG_Q_E). */
typedef struct {
    int32_t ph1d, ph2d; /* p_id h_id [Pa m], Q_PH */
    int32_t e1, e2;     /* previous energy errors [J], Q_E */
    int started;
} pneuleg_ctrl_q_t;

void pneuleg_ctrl_q_init(pneuleg_ctrl_q_t *c);
/* One period: z_q in Q_Z [m], p1_q p2_q in Q_P [Pa gauge] -> u1_q u2_q in Q_U [V]. */
void pneuleg_ctrl_q_step(pneuleg_ctrl_q_t *c, int32_t z_q, int32_t p1_q, int32_t p2_q,
                         int32_t *u1_q, int32_t *u2_q);
/* Float wrapper: inputs clamped to PNEULEG_{Z,P}_IN_{MIN,MAX}, converted as _IQN(x) does (truncation
 * towards zero); outputs converted back to volts. */
void pneuleg_ctrl_q_step_f(pneuleg_ctrl_q_t *c, float z_m, float p1_Pa, float p2_Pa,
                           float *u1_V, float *u2_V);

/* The IQmath multiply: a in Qa times b in Qb into Q(Qa + Qb - shift). */
int32_t pneuleg_iq_mpy(int32_t a, int32_t b, int shift);

#endif /* PNEULEG_CTRL_H */
