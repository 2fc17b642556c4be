/* The prediction of F under an input plan and its exact derivative, for ctypes
 * (SPEC §3, §6): the NMPC's SQP and MPC-NPLT on the Python orchestration
 * (auvftc.controllers.kernel.sensitivity). The arithmetic is auv_rollout_sensitivity of
 * the shared header; auvftc.model.dynamics.rollout_sensitivity is its numpy oracle.
 *
 * Pure C11, no Python, no BLAS: compiled with the system compiler, loaded with ctypes.
 */
#include "../../model/kernel/auv_sensitivity.h"

/* Y (N x 6), dY (6N x 3Nu); work: AUV_SENS_WORK(Nu) doubles. 0, or 1 if not finite. */
int rollout_sensitivity(const double *veh, const double *x0, const double *U, int N,
                               int Nu, const double *gam, const double *dc, double Ts,
                               int substeps, double *Y, double *dY, double *work)
{
    return auv_rollout_sensitivity(veh, x0, U, N, Nu, gam, dc, Ts, substeps, Y, dY, work);
}
