/* pneuleg_ctrl.c: the energy-PD controller, floating and fixed point (see pneuleg_ctrl.h).
 *
 * The fixed-point step is bit-exact with pneuleg_jax.export.fixed_controller (the Python
 * emulation the closed-loop co-simulation uses); the floating-point step follows
 * pneuleg_jax.controller.energy_pd operation by operation.
 */
#include "pneuleg_ctrl.h"

/* ---- floating point ------------------------------------------------------------------------ */

static pneuleg_real_t clip_u(pneuleg_real_t u)
{
    if (u < (pneuleg_real_t)PNEULEG_U_MIN) return (pneuleg_real_t)PNEULEG_U_MIN;
    if (u > (pneuleg_real_t)PNEULEG_U_MAX) return (pneuleg_real_t)PNEULEG_U_MAX;
    return u;
}

/* Eq. 9 from gauge pressure, in the model's order of operations. */
static pneuleg_real_t energy1(pneuleg_real_t z, pneuleg_real_t p1)
{
    return p1 * (pneuleg_real_t)PNEULEG_A
           * ((pneuleg_real_t)PNEULEG_S - z + (pneuleg_real_t)PNEULEG_Z10)
           / ((pneuleg_real_t)PNEULEG_K - (pneuleg_real_t)1.0);
}

static pneuleg_real_t energy2(pneuleg_real_t z, pneuleg_real_t p2)
{
    return p2 * (pneuleg_real_t)PNEULEG_A * (z + (pneuleg_real_t)PNEULEG_Z20)
           / ((pneuleg_real_t)PNEULEG_K - (pneuleg_real_t)1.0);
}

void pneuleg_ctrl_init(pneuleg_ctrl_t *c)
{
    c->E1d = energy1((pneuleg_real_t)PNEULEG_ZD, (pneuleg_real_t)PNEULEG_P1D)
             + (pneuleg_real_t)PNEULEG_DE1;
    c->E2d = energy2((pneuleg_real_t)PNEULEG_ZD, (pneuleg_real_t)PNEULEG_P2D)
             + (pneuleg_real_t)PNEULEG_DE2;
    c->e1 = 0;
    c->e2 = 0;
    c->started = 0;
}

/* The dead band on an energy error: zero within +-b, unchanged outside. Below the sensors'
 * resolution the error is quantisation, not a state to correct; without the band the valves
 * chatter between neighbouring converter codes at rest. (Unchanged outside, not shrunk by b:
 * shrinking weakens the approach and the piston sticks further short, measured in the
 * co-simulation.) */
static pneuleg_real_t band_real(pneuleg_real_t e, pneuleg_real_t b)
{
    return (e > b || e < -b) ? e : (pneuleg_real_t)0;
}

static void step_real(pneuleg_ctrl_t *c, pneuleg_real_t z, pneuleg_real_t p1, pneuleg_real_t p2,
                      pneuleg_real_t *u1, pneuleg_real_t *u2)
{
    const pneuleg_real_t Tc = (pneuleg_real_t)PNEULEG_TC;
    pneuleg_real_t e1 = band_real(c->E1d - energy1(z, p1), (pneuleg_real_t)PNEULEG_DB1);
    pneuleg_real_t e2 = band_real(c->E2d - energy2(z, p2), (pneuleg_real_t)PNEULEG_DB2);
    pneuleg_real_t de1 = c->started ? (e1 - c->e1) / Tc : (pneuleg_real_t)0;
    pneuleg_real_t de2 = c->started ? (e2 - c->e2) / Tc : (pneuleg_real_t)0;
    *u1 = clip_u((pneuleg_real_t)PNEULEG_U0 + (pneuleg_real_t)PNEULEG_KP1 * e1
                 + (pneuleg_real_t)PNEULEG_KD1 * de1);
    *u2 = clip_u((pneuleg_real_t)PNEULEG_U0 + (pneuleg_real_t)PNEULEG_KP2 * e2
                 + (pneuleg_real_t)PNEULEG_KD2 * de2);
    c->e1 = e1;
    c->e2 = e2;
    c->started = 1;
}

void pneuleg_ctrl_step(pneuleg_ctrl_t *c, float z_m, float p1_Pa, float p2_Pa, float *u1_V,
                       float *u2_V)
{
    pneuleg_real_t u1, u2;
    step_real(c, z_m, p1_Pa, p2_Pa, &u1, &u2);
    *u1_V = (float)u1;
    *u2_V = (float)u2;
}

void pneuleg_ctrl_step_d(pneuleg_ctrl_t *c, double z_m, double p1_Pa, double p2_Pa, double *u1_V,
                         double *u2_V)
{
    pneuleg_real_t u1, u2;
    step_real(c, (pneuleg_real_t)z_m, (pneuleg_real_t)p1_Pa, (pneuleg_real_t)p2_Pa, &u1, &u2);
    *u1_V = u1;
    *u2_V = u2;
}

/* ---- fixed point (IQmath arithmetic) ------------------------------------------------------- */

/* Right shifts of the multiplies: Qa + Qb - Qresult. */
#define SH_PH (PNEULEG_Q_P + PNEULEG_Q_Z - PNEULEG_Q_PH)
#define SH_E (PNEULEG_CE_Q + PNEULEG_Q_PH - PNEULEG_Q_E)
#define SH_KP1 (PNEULEG_KP1_Q + PNEULEG_Q_E - PNEULEG_Q_U)
#define SH_KP2 (PNEULEG_KP2_Q + PNEULEG_Q_E - PNEULEG_Q_U)
#define SH_KDT1 (PNEULEG_KDT1_Q + PNEULEG_Q_E - PNEULEG_Q_U)
#define SH_KDT2 (PNEULEG_KDT2_Q + PNEULEG_Q_E - PNEULEG_Q_U)
#if SH_PH < 0 || SH_E < 0 || SH_KP1 < 0 || SH_KP2 < 0 || SH_KDT1 < 0 || SH_KDT2 < 0
#error "pneuleg_gains.h: Q formats give a negative multiply shift"
#endif

/* The C28x shifts right arithmetically (towards -inf), as IQmath's _IQNmpy relies on. C99 leaves
 * >> of a negative number implementation-defined, so floor it explicitly. */
int32_t pneuleg_iq_mpy(int32_t a, int32_t b, int shift)
{
    int64_t prod = (int64_t)a * (int64_t)b;
    int64_t r = prod >= 0 ? (prod >> shift) : -(((-prod) - 1) >> shift) - 1;
    return (int32_t)r;
}

static int32_t energy_error_q(int32_t ph_d, int32_t p_q, int32_t h_q, int32_t de_q)
{
    int32_t ph = pneuleg_iq_mpy(p_q, h_q, SH_PH);
    return pneuleg_iq_mpy(PNEULEG_CE_IQ, ph_d - ph, SH_E) + de_q;
}

static int32_t band_q(int32_t e, int32_t b)
{
    return (e > b || e < -b) ? e : 0;
}

static int32_t clip_u_q(int32_t u)
{
    if (u < PNEULEG_U_MIN_IQ) return PNEULEG_U_MIN_IQ;
    if (u > PNEULEG_U_MAX_IQ) return PNEULEG_U_MAX_IQ;
    return u;
}

void pneuleg_ctrl_q_init(pneuleg_ctrl_q_t *c)
{
    c->ph1d = pneuleg_iq_mpy(PNEULEG_P1D_IQ, PNEULEG_L1_IQ - PNEULEG_ZD_IQ, SH_PH);
    c->ph2d = pneuleg_iq_mpy(PNEULEG_P2D_IQ, PNEULEG_ZD_IQ + PNEULEG_Z20_IQ, SH_PH);
    c->e1 = 0;
    c->e2 = 0;
    c->started = 0;
}

void pneuleg_ctrl_q_step(pneuleg_ctrl_q_t *c, int32_t z_q, int32_t p1_q, int32_t p2_q,
                         int32_t *u1_q, int32_t *u2_q)
{
    int32_t e1 = band_q(energy_error_q(c->ph1d, p1_q, PNEULEG_L1_IQ - z_q, PNEULEG_DE1_IQ),
                        PNEULEG_DB1_IQ);
    int32_t e2 = band_q(energy_error_q(c->ph2d, p2_q, z_q + PNEULEG_Z20_IQ, PNEULEG_DE2_IQ),
                        PNEULEG_DB2_IQ);
    int32_t d1 = c->started ? e1 - c->e1 : 0;
    int32_t d2 = c->started ? e2 - c->e2 : 0;
    *u1_q = clip_u_q(PNEULEG_U0_IQ + pneuleg_iq_mpy(PNEULEG_KP1_IQ, e1, SH_KP1)
                     + pneuleg_iq_mpy(PNEULEG_KDT1_IQ, d1, SH_KDT1));
    *u2_q = clip_u_q(PNEULEG_U0_IQ + pneuleg_iq_mpy(PNEULEG_KP2_IQ, e2, SH_KP2)
                     + pneuleg_iq_mpy(PNEULEG_KDT2_IQ, d2, SH_KDT2));
    c->e1 = e1;
    c->e2 = e2;
    c->started = 1;
}

/* _IQN(x): scale by 2^N and truncate towards zero, after clamping to the header's bound. */
static int32_t to_q(double x, int q, double lo, double hi)
{
    if (x > hi) x = hi;
    if (x < lo) x = lo;
    return (int32_t)(x * (double)((int64_t)1 << q));
}

void pneuleg_ctrl_q_step_f(pneuleg_ctrl_q_t *c, float z_m, float p1_Pa, float p2_Pa,
                           float *u1_V, float *u2_V)
{
    int32_t u1, u2;
    pneuleg_ctrl_q_step(c, to_q(z_m, PNEULEG_Q_Z, PNEULEG_Z_IN_MIN, PNEULEG_Z_IN_MAX),
                        to_q(p1_Pa, PNEULEG_Q_P, PNEULEG_P_IN_MIN, PNEULEG_P_IN_MAX),
                        to_q(p2_Pa, PNEULEG_Q_P, PNEULEG_P_IN_MIN, PNEULEG_P_IN_MAX), &u1, &u2);
    *u1_V = (float)((double)u1 / (double)((int64_t)1 << PNEULEG_Q_U));
    *u2_V = (float)((double)u2 / (double)((int64_t)1 << PNEULEG_Q_U));
}
