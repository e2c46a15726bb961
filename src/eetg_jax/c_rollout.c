// The C backend's physics loop (rollout_c.py, c_kernel.py): the same mj_setState / mj_step /
// mj_getState sequence as a run of mujoco.rollout calls of `call_steps` physics steps each
// (python/mujoco/rollout.cc's _unsafe_rollout), the state and the rebuilt warm start carried
// from call to call as CPhysics did in Python, but in one C call: each world runs all its steps
// on one thread (its model and data stay in cache), and the calling thread works too.
//
// Bit for bit the old loop: per "call" the state is set from the last one recorded, the warm
// start is (qvel after the last step - qvel after the one before) / dt (the initial warm start
// for the first call) and the warning counters are cleared; a world with a warning repeats its
// current state and sensors to the end of that call. Built with -ffp-contract=off and no
// fast-math, so the one piece of arithmetic (a difference and a quotient) rounds as numpy's.
#include <mujoco/mujoco.h>
#include <pthread.h>
#include <stdatomic.h>
#include <stddef.h>
#include <stdint.h>

typedef struct {
  const mjModel* const* m;
  mjData* const* d;
  int nroll, nstep, call_steps;
  const mjtNum *state0, *warm0, *ctrl;
  mjtNum *state, *sens;
  mjtNum dt;
  atomic_int next;
} Job;

typedef struct {
  Job* job;
  int id;
} Worker;

static int any_warning(const mjData* d) {
  for (int i = 0; i < mjNWARNING; i++) {
    if (d->warning[i].number) return 1;
  }
  return 0;
}

static void run_world(const Job* j, mjData* d, int r) {
  const mjModel* m = j->m[r];
  size_t nstate = (size_t)mj_stateSize(m, mjSTATE_FULLPHYSICS);
  size_t nctrl = (size_t)mj_stateSize(m, mjSTATE_CTRL);
  size_t ns = (size_t)m->nsensordata;
  int nq = m->nq, nv = m->nv, nbody = m->nbody, neq = m->neq;
  size_t base = (size_t)r * (size_t)j->nstep;
  mju_zero(d->qfrc_applied, nv);  // mujoco.rollout clears what the control spec leaves out
  mju_zero(d->xfrc_applied, 6 * nbody);
  for (int a = 0; a < j->nstep; a += j->call_steps) {
    int end = a + j->call_steps < j->nstep ? a + j->call_steps : j->nstep;
    for (int i = 0; i < nbody; i++) {
      int id = m->body_mocapid[i];
      if (id >= 0) {
        mju_copy3(d->mocap_pos + 3 * id, m->body_pos + 3 * i);
        mju_copy4(d->mocap_quat + 4 * id, m->body_quat + 4 * i);
      }
    }
    for (int i = 0; i < neq; i++) d->eq_active[i] = m->eq_active0[i];
    if (a == 0) {
      mj_setState(m, d, j->state0 + (size_t)r * nstate, mjSTATE_FULLPHYSICS);
      mju_copy(d->qacc_warmstart, j->warm0 + (size_t)r * nv, nv);
    } else {
      const mjtNum* last = j->state + (base + a - 1) * nstate;
      const mjtNum* prev = a >= 2 ? j->state + (base + a - 2) * nstate : j->state0 + (size_t)r * nstate;
      mj_setState(m, d, last, mjSTATE_FULLPHYSICS);
      for (int i = 0; i < nv; i++) {
        // Euler (eulerdamp off): qvel' = qvel + dt qacc, so this is the last step's qacc
        d->qacc_warmstart[i] = (last[1 + nq + i] - prev[1 + nq + i]) / j->dt;
      }
    }
    for (int i = 0; i < mjNWARNING; i++) d->warning[i].number = 0;
    for (int t = a; t < end; t++) {
      size_t step = base + t;
      if (any_warning(d)) {
        for (; t < end; t++) {
          step = base + t;
          mj_getState(m, d, j->state + step * nstate, mjSTATE_FULLPHYSICS);
          mju_copy(j->sens + step * ns, d->sensordata, ns);
        }
        break;
      }
      mj_setState(m, d, j->ctrl + step * nctrl, mjSTATE_CTRL);
      mj_step(m, d);
      mj_getState(m, d, j->state + step * nstate, mjSTATE_FULLPHYSICS);
      mju_copy(j->sens + step * ns, d->sensordata, ns);
    }
  }
}

static void* work(void* arg) {
  Worker* w = (Worker*)arg;
  Job* j = w->job;
  for (;;) {
    int r = atomic_fetch_add(&j->next, 1);
    if (r >= j->nroll) break;
    run_world(j, j->d[w->id], r);
  }
  return NULL;
}

// Runs nroll worlds for nstep physics steps on nthread threads (the caller's among them);
// m: nroll models, d: nthread datas; state0 (nroll x nstate), warm0 (nroll x nv), ctrl
// (nroll x nstep x nu) in; state (nroll x nstep x nstate), sens (nroll x nstep x nsensordata)
// out. Returns the number of threads used.
int eetg_rollout(const mjModel* const* m, mjData* const* d, int nthread, int nroll, int nstep,
                 int call_steps, const mjtNum* state0, const mjtNum* warm0, const mjtNum* ctrl,
                 mjtNum* state, mjtNum* sens, mjtNum dt) {
  enum { MAX_THREADS = 256 };
  Job job = {m, d, nroll, nstep, call_steps, state0, warm0, ctrl, state, sens, dt, 0};
  Worker workers[MAX_THREADS];
  pthread_t threads[MAX_THREADS];
  if (nthread > nroll) nthread = nroll;
  if (nthread > MAX_THREADS) nthread = MAX_THREADS;
  if (nthread < 1) nthread = 1;
  int started = 1;
  for (int i = 1; i < nthread; i++) {
    workers[i].job = &job;
    workers[i].id = i;
    if (pthread_create(&threads[i], NULL, work, &workers[i]) != 0) break;
    started++;
  }
  workers[0].job = &job;
  workers[0].id = 0;
  work(&workers[0]);
  for (int i = 1; i < started; i++) pthread_join(threads[i], NULL);
  return started;
}
