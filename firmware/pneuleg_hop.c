/* pneuleg_hop.c: the hop state machine around the energy-PD (see pneuleg_hop.h). */
#include "pneuleg_hop.h"

#define K_MAX INT32_C(1073741824) /* period counters saturate here (2^30) */

/* The thrust length after a flight of k periods (switch seen off to seen on), in Q16 periods:
 * n_q - K_AIR (k - N_AIR), clipped to [0, N_T_MAX] (64-bit: no overflow for any k). */
static int32_t adjust_thrust(int32_t n_q, int32_t k)
{
    const int64_t err = (int64_t)k - PNEULEG_HOP_N_AIR;
    int64_t n = (int64_t)n_q - (int64_t)PNEULEG_HOP_K_AIR_Q16 * err;
    const int64_t n_max = (int64_t)PNEULEG_HOP_N_T_MAX << 16;
    if (n < 0) n = 0;
    if (n > n_max) n = n_max;
    return (int32_t)n;
}

/* The transitions of one sample, in HOPPING.md's order; *k: periods since the phase began,
 * reset to 0 on a change. falling: z is below the previous sample's. *n_q: the coming thrust's
 * length (Q16 periods), set from a hop's flight when HOP_N_AIR > 0, from hop HOP_AIR_FROM_HOP
 * on, when the count is more than HOP_AIR_DEAD from HOP_N_AIR; *thrusts: THRUSTs ended so far
 * (counted up to HOP_AIR_FROM_HOP). */
static int transition(int phase, int32_t *k, int sw, int falling, int32_t *n_q, int *thrusts)
{
    if (phase == PNEULEG_HOP_FLIGHT && sw && *k >= PNEULEG_HOP_N_FLIGHT_MIN) {
        const int32_t err = *k - PNEULEG_HOP_N_AIR; /* k <= 2^30: no overflow */
        if (PNEULEG_HOP_N_AIR > 0 && *thrusts >= PNEULEG_HOP_AIR_FROM_HOP &&
            (err > PNEULEG_HOP_AIR_DEAD || err < -PNEULEG_HOP_AIR_DEAD))
            *n_q = adjust_thrust(*n_q, *k);
        phase = PNEULEG_HOP_COMPRESSION;
        *k = 0;
    }
    if (phase == PNEULEG_HOP_COMPRESSION) {
        int fire = PNEULEG_HOP_TRIGGER == 1 ? *k >= PNEULEG_HOP_N_D : falling;
        if (!sw) {
            phase = PNEULEG_HOP_FLIGHT;
            *k = 0;
        } else if (fire) {
            phase = PNEULEG_HOP_THRUST;
            *k = 0;
        }
    }
    if (phase == PNEULEG_HOP_THRUST && !sw && *k >= PNEULEG_HOP_N_THRUST_MIN) {
        phase = PNEULEG_HOP_FLIGHT;
        *k = 0;
        if (*thrusts < PNEULEG_HOP_AIR_FROM_HOP) ++*thrusts;
    }
    return phase;
}

/* The thrust's share (Q16, 0..65536) of the period k periods into THRUST, for a length of n_q
 * Q16 periods: whole periods 65536, the period holding the end its fraction, then 0. */
static int32_t thrust_share(int32_t k, int32_t n_q)
{
    const int32_t whole = n_q >> 16;
    if (k < whole) return INT32_C(65536);
    return k == whole ? (n_q & INT32_C(0xFFFF)) : 0;
}

static int32_t next_k(int32_t k)
{
    return k < K_MAX ? k + 1 : K_MAX;
}

/* ---- floating point ------------------------------------------------------------------------ */

static pneuleg_real_t clip_v(pneuleg_real_t u)
{
    if (u < (pneuleg_real_t)PNEULEG_U_MIN) return (pneuleg_real_t)PNEULEG_U_MIN;
    if (u > (pneuleg_real_t)PNEULEG_U_MAX) return (pneuleg_real_t)PNEULEG_U_MAX;
    return u;
}

void pneuleg_hop_init(pneuleg_hop_t *h)
{
    pneuleg_ctrl_init(&h->pd);
    h->phase = PNEULEG_HOP_FLIGHT;
    h->k = 0;
    h->z_prev = 0;
    h->has_prev = 0;
    h->n_q = (int32_t)(PNEULEG_HOP_N_T << 16);
    h->thrusts = 0;
}

void pneuleg_hop_step_d(pneuleg_hop_t *h, double z_m, double p1_Pa, double p2_Pa, int sw,
                        double *u1_V, double *u2_V)
{
    const pneuleg_real_t z = (pneuleg_real_t)z_m;
    const pneuleg_real_t u0 = clip_v((pneuleg_real_t)PNEULEG_U0);
    const int before = h->phase;
    h->phase = transition(h->phase, &h->k, sw != 0, h->has_prev && z < h->z_prev, &h->n_q,
                          &h->thrusts);
    if (h->phase == PNEULEG_HOP_FLIGHT) {
        if (before != PNEULEG_HOP_FLIGHT) pneuleg_ctrl_init(&h->pd); /* derivative restarts */
        pneuleg_ctrl_step_d(&h->pd, z_m, p1_Pa, p2_Pa, u1_V, u2_V);
    } else if (h->phase == PNEULEG_HOP_THRUST && thrust_share(h->k, h->n_q) > 0) {
        const pneuleg_real_t f = (pneuleg_real_t)thrust_share(h->k, h->n_q) / 65536;
        *u1_V = clip_v((pneuleg_real_t)PNEULEG_U0 + (pneuleg_real_t)PNEULEG_HOP_DU * f);
        *u2_V = clip_v((pneuleg_real_t)PNEULEG_U0 - (pneuleg_real_t)PNEULEG_HOP_DU * f);
    } else {
        *u1_V = u0;
        *u2_V = u0;
    }
    h->k = next_k(h->k);
    h->z_prev = z;
    h->has_prev = 1;
}

void pneuleg_hop_step(pneuleg_hop_t *h, float z_m, float p1_Pa, float p2_Pa, int sw,
                      float *u1_V, float *u2_V)
{
    double u1, u2;
    pneuleg_hop_step_d(h, z_m, p1_Pa, p2_Pa, sw, &u1, &u2);
    *u1_V = (float)u1;
    *u2_V = (float)u2;
}

int pneuleg_hop_phase(const pneuleg_hop_t *h)
{
    return h->phase;
}

/* ---- fixed point --------------------------------------------------------------------------- */

static int32_t clip_q(int32_t u)
{
    if (u < PNEULEG_U_MIN_IQ) return PNEULEG_U_MIN_IQ;
    if (u > PNEULEG_U_MAX_IQ) return PNEULEG_U_MAX_IQ;
    return u;
}

void pneuleg_hop_q_init(pneuleg_hop_q_t *h)
{
    pneuleg_ctrl_q_init(&h->pd);
    h->phase = PNEULEG_HOP_FLIGHT;
    h->k = 0;
    h->z_prev = 0;
    h->has_prev = 0;
    h->n_q = (int32_t)(PNEULEG_HOP_N_T << 16);
    h->thrusts = 0;
}

void pneuleg_hop_q_step(pneuleg_hop_q_t *h, int32_t z_q, int32_t p1_q, int32_t p2_q, int sw,
                        int32_t *u1_q, int32_t *u2_q)
{
    const int before = h->phase;
    h->phase = transition(h->phase, &h->k, sw != 0, h->has_prev && z_q < h->z_prev, &h->n_q,
                          &h->thrusts);
    if (h->phase == PNEULEG_HOP_FLIGHT) {
        if (before != PNEULEG_HOP_FLIGHT) pneuleg_ctrl_q_init(&h->pd); /* derivative restarts */
        pneuleg_ctrl_q_step(&h->pd, z_q, p1_q, p2_q, u1_q, u2_q);
    } else if (h->phase == PNEULEG_HOP_THRUST && thrust_share(h->k, h->n_q) > 0) {
        const int64_t share = thrust_share(h->k, h->n_q);
        const int32_t du = (int32_t)(((int64_t)PNEULEG_HOP_DU_IQ * share) >> 16);
        *u1_q = clip_q(PNEULEG_U0_IQ + du);
        *u2_q = clip_q(PNEULEG_U0_IQ - du);
    } else {
        *u1_q = clip_q(PNEULEG_U0_IQ);
        *u2_q = clip_q(PNEULEG_U0_IQ);
    }
    h->k = next_k(h->k);
    h->z_prev = z_q;
    h->has_prev = 1;
}

/* _IQN(x) as pneuleg_ctrl_q_step_f converts: clamp to the header's bound, scale by 2^q,
 * truncate towards zero. */
static int32_t to_q(double x, int q, double lo, double hi)
{
    if (x > hi) x = hi;
    if (x < lo) x = lo;
    return (int32_t)(x * (double)((int64_t)1 << q));
}

void pneuleg_hop_q_step_f(pneuleg_hop_q_t *h, float z_m, float p1_Pa, float p2_Pa, int sw,
                          float *u1_V, float *u2_V)
{
    int32_t u1, u2;
    pneuleg_hop_q_step(h, to_q(z_m, PNEULEG_Q_Z, PNEULEG_Z_IN_MIN, PNEULEG_Z_IN_MAX),
                       to_q(p1_Pa, PNEULEG_Q_P, PNEULEG_P_IN_MIN, PNEULEG_P_IN_MAX),
                       to_q(p2_Pa, PNEULEG_Q_P, PNEULEG_P_IN_MIN, PNEULEG_P_IN_MAX), sw, &u1,
                       &u2);
    *u1_V = (float)((double)u1 / (double)((int64_t)1 << PNEULEG_Q_U));
    *u2_V = (float)((double)u2 / (double)((int64_t)1 << PNEULEG_Q_U));
}

int pneuleg_hop_q_phase(const pneuleg_hop_q_t *h)
{
    return h->phase;
}
