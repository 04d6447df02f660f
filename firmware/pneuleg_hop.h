/* pneuleg_hop.h: the hop controller of the pneumatic leg (HOPPING.md), portable C99, for the
 * rig's TI TMS320F2812: the energy-PD of pneuleg_ctrl.c inside a FLIGHT / COMPRESSION / THRUST
 * state machine, run every period Tc from z [m], the GAUGE pressures p1 p2 [Pa] and the
 * touchdown switch (0 off, else on) as the DSP reads it.
 *
 *  FLIGHT       the energy-PD (pneuleg_ctrl_step / pneuleg_ctrl_q_step) at the flight set
 *               points, exported as pneuleg_gains.h's ZD P1D P2D; its derivative memory restarts
 *               on entry. -> COMPRESSION at the first sample with the switch on, once
 *               PNEULEG_HOP_N_FLIGHT_MIN periods of flight have passed (from init: release).
 *  COMPRESSION  both valves at the null u0. -> THRUST at the first sample with z below the
 *               previous sample's (trigger 0, maximum compression) or PNEULEG_HOP_N_D periods
 *               after the switch (trigger 1); -> FLIGHT if the switch goes off first (lost hop).
 *  THRUST       u1 = u0 + DU, u2 = u0 - DU (DU = 5 a_T) for the thrust length (at first
 *               PNEULEG_HOP_N_T periods), then the null. -> FLIGHT at the first sample with the
 *               switch off, at least PNEULEG_HOP_N_THRUST_MIN periods after THRUST began.
 * The flight-time regulator (PNEULEG_HOP_N_AIR > 0): a hop's flight, k periods from the
 * switch seen off to seen on, changes the next thrust length by K_AIR (N_AIR - k) periods
 * (Q16 integers, within 0..PNEULEG_HOP_N_T_MAX), from hop PNEULEG_HOP_AIR_FROM_HOP on and
 * when k is more than PNEULEG_HOP_AIR_DEAD from N_AIR, so the hop keeps its height on a plant
 * whose supply or friction differ from the tuned one. The period that holds the length's end
 * commands the fraction of DU (a whole-period length has none).
 * The transitions are taken in that order within one sample; the commands are the phase's the
 * sample ends in, clipped to 0..10 V. All times are whole periods (pneuleg.hop_firmware).
 *
 * Float (pneuleg_hop_init / pneuleg_hop_step[_d]) and fixed point (pneuleg_hop_q_init /
 * pneuleg_hop_q_step[_f]), as pneuleg_ctrl.h. The fixed-point step is bit-exact with
 * pneuleg.hop_firmware.fixed_hop_controller, the float one follows
 * pneuleg_jax.hop_controller.hop_controller (whole_periods=True).
 */
#ifndef PNEULEG_HOP_H
#define PNEULEG_HOP_H

#include <stdint.h>

#include "pneuleg_ctrl.h"
#include "pneuleg_hop_consts.h"

enum { PNEULEG_HOP_FLIGHT = 0, PNEULEG_HOP_COMPRESSION = 1, PNEULEG_HOP_THRUST = 2 };

/* Floating-point hop controller state. */
typedef struct {
    pneuleg_ctrl_t pd;     /* the flight law */
    int phase;             /* PNEULEG_HOP_FLIGHT .. PNEULEG_HOP_THRUST */
    int32_t k;             /* periods since the phase began (0 at its first sample) */
    pneuleg_real_t z_prev; /* the previous sample's z */
    int has_prev;          /* a previous sample exists */
    int32_t n_q;           /* the coming thrust's length [Q16 periods] (HOP_N_AIR: adjusted) */
    int thrusts;           /* THRUSTs ended, counted up to HOP_AIR_FROM_HOP */
} pneuleg_hop_t;

void pneuleg_hop_init(pneuleg_hop_t *h);
/* One period: z_m [m], gauge p1_Pa p2_Pa [Pa], the switch -> commands [V]; h->phase is the
 * phase the sample ended in. */
void pneuleg_hop_step(pneuleg_hop_t *h, float z_m, float p1_Pa, float p2_Pa, int sw,
                      float *u1_V, float *u2_V);
void pneuleg_hop_step_d(pneuleg_hop_t *h, double z_m, double p1_Pa, double p2_Pa, int sw,
                        double *u1_V, double *u2_V);
int pneuleg_hop_phase(const pneuleg_hop_t *h);

/* Fixed-point hop controller state. */
typedef struct {
    pneuleg_ctrl_q_t pd;
    int phase;
    int32_t k;
    int32_t z_prev; /* Q_Z */
    int has_prev;
    int32_t n_q;
    int thrusts;
} pneuleg_hop_q_t;

void pneuleg_hop_q_init(pneuleg_hop_q_t *h);
/* One period: z_q in Q_Z, p1_q p2_q in Q_P, the switch -> u1_q u2_q in Q_U. */
void pneuleg_hop_q_step(pneuleg_hop_q_t *h, int32_t z_q, int32_t p1_q, int32_t p2_q, int sw,
                        int32_t *u1_q, int32_t *u2_q);
/* Float wrapper: inputs clamped and converted as pneuleg_ctrl_q_step_f does. */
void pneuleg_hop_q_step_f(pneuleg_hop_q_t *h, float z_m, float p1_Pa, float p2_Pa, int sw,
                          float *u1_V, float *u2_V);
int pneuleg_hop_q_phase(const pneuleg_hop_q_t *h);

#endif /* PNEULEG_HOP_H */
