/* plant.h: what plant.c (set-up, magnet, outputs) shares with plant_step.c (the step). */
#ifndef HP_PLANT_H
#define HP_PLANT_H

#include "instance.h"

#define R(name) (I->st.r[VR_##name])
#define INT(name) (I->st.i[VR_##name])
#define NQ 3 /* the actuator-parameter magnet-derivative columns (f, p, moment): zero here */

void pl_cross(const double *a, const double *b, double *c);
void pl_matvec3(const double *A, const double *v, double *out);
/* Python's repr of a list of three floats, "[a, b, c]" */
void pl_list3(const double *v, char *buf, size_t n);
/* the kernel status as the error the pythonfmu plant reports (PlantModel.raise_status) */
void pl_status_message(Instance *I, int status, const double *x, const double *pm, char *msg, size_t n);
/* the magnet inputs: 0 with the reason in msg when refused */
int pl_read_magnet(Instance *I, hp_magnet *mag, char *msg, size_t n);
/* the input tangents: 1 read, 0 none (all zero, or no magnet), -1 refused */
int pl_read_tangents(Instance *I, const hp_magnet *mag, double tan[HP_NTAN][12], char *msg, size_t n);
/* the magnet after moving uniformly for tau (and its tangent columns when tan is given) */
void pl_advance_magnet(hp_magnet *mag, double tau, double (*tan)[12]);
void pl_publish_state(Instance *I);
/* every output at the state with the magnet at mag; aux (HP_N_AUX) filled when not NULL;
 * a kernel status other than HP_OK publishes nothing */
int pl_publish(Instance *I, const hp_magnet *mag, double *aux_out);

#endif
