// The C backend's physics loop (rollout_c.py, c_kernel.py): the same mj_setState / mj_step /
// mj_getState sequence as a run of mujoco.rollout calls of `call_steps` physics steps each
// (python/mujoco/rollout.cc's _unsafe_rollout), the state and the rebuilt warm start carried
// from call to call as CPhysics did in Python, but in one C call: each world runs all its steps
// on one thread (its model and data stay in cache), and the calling thread works too.
// One call at a time (call_mu), whichever CPhysics makes it.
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
  const float* x;  // [nroll x n_in]: qpos (hi, lo), qvel (hi, lo), warm (hi, lo), targets, fp, live
  float* out;      // [nroll x n_out]: the same three pairs, qpos [S x nq], qvel [S x nv], tau [S]
  const mjtNum* template_state;  // the state entries that are not time, qpos, qvel
  int ncontrol, substeps, nu, n_in, n_out;
  mjtNum t0;
} Packed;

typedef struct {
  const mjModel* const* m;
  mjData* const* d;
  int nroll, nstep, call_steps;
  mjtNum *state0, *warm0, *ctrl;  // written by the packed step, read by run_world
  mjtNum *state, *sens;
  mjtNum dt;
  const Packed* packed;  // NULL: a plain rollout
  atomic_int next;
} Job;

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

// float32 (hi, lo) pair -> float64, and back: as numpy's hi + lo, x.astype(f32) and
// (x - hi).astype(f32) in rollout_c.py
static void join(const float* hi, const float* lo, mjtNum* x, int n) {
  for (int i = 0; i < n; i++) x[i] = (mjtNum)hi[i] + (mjtNum)lo[i];
}

static void split(const mjtNum* x, float* hi, float* lo, int n) {
  for (int i = 0; i < n; i++) {
    hi[i] = (float)x[i];
    lo[i] = (float)(x[i] - (mjtNum)hi[i]);
  }
}

// One world of a packed step (CPhysics.step_packed's numpy path, bit for bit): decode its
// row of x, run it if live, encode its row of out (all but tau, which numpy sums).
static void packed_world(const Job* j, mjData* d, int r) {
  const Packed* p = j->packed;
  const mjModel* m = j->m[r];
  int nq = m->nq, nv = m->nv, nu = p->nu, k = p->substeps, ns = j->nstep / k;
  size_t nstate = (size_t)mj_stateSize(m, mjSTATE_FULLPHYSICS);
  const float* x = p->x + (size_t)r * p->n_in;
  float* out = p->out + (size_t)r * p->n_out;
  float *q_s = out + 2 * nq + 4 * nv, *v_s = q_s + (size_t)ns * nq;
  mjtNum q[512], v[512], w[512], warm_end[512];  // nq, nv <= 512 (checked in Python)
  join(x, x + nq, q, nq);
  join(x + 2 * nq, x + 2 * nq + nv, v, nv);
  join(x + 2 * nq + 2 * nv, x + 2 * nq + 3 * nv, w, nv);
  const float* targets = x + 2 * nq + 4 * nv;
  if (!(x[p->n_in - 1] > 0.5f)) {  // not live: returned unchanged
    for (int t = 0; t < ns; t++) {
      for (int i = 0; i < nq; i++) q_s[(size_t)t * nq + i] = (float)q[i];
      for (int i = 0; i < nv; i++) v_s[(size_t)t * nv + i] = (float)v[i];
    }
    split(q, out, out + nq, nq);
    split(v, out + 2 * nq, out + 2 * nq + nv, nv);
    split(w, out + 2 * nq + 2 * nv, out + 2 * nq + 3 * nv, nv);
    return;
  }
  mjtNum* s0 = j->state0 + (size_t)r * nstate;
  mju_copy(s0, p->template_state, (int)nstate);
  s0[0] = p->t0;  // time: a warning stops it, or resets it to 0 (MuJoCo's autoreset)
  mju_copy(s0 + 1, q, nq);
  mju_copy(s0 + 1 + nq, v, nv);
  mju_copy(j->warm0 + (size_t)r * nv, w, nv);
  mjtNum* ctrl = j->ctrl + (size_t)r * j->nstep * p->ncontrol;
  for (int t = 0; t < j->nstep; t++) {
    for (int i = 0; i < nu; i++) ctrl[(size_t)t * nu + i] = (mjtNum)targets[(size_t)(t / k) * nu + i];
  }
  run_world(j, d, r);
  const mjtNum* st = j->state + (size_t)r * j->nstep * nstate;
  int ok = 1;
  for (int c = 0; c < ns; c++) {
    for (int t = c * k; t < (c + 1) * k; t++) {
      mjtNum gap = (st[(size_t)t * nstate] - p->t0) - j->dt * (mjtNum)(t + 1);
      ok = ok && (mju_abs(gap) < 0.25 * j->dt);
    }
    const mjtNum* last = st + (size_t)((c + 1) * k - 1) * nstate;
    for (int i = 0; i < nq; i++) q_s[(size_t)c * nq + i] = ok ? (float)last[1 + i] : NAN;
    for (int i = 0; i < nv; i++) v_s[(size_t)c * nv + i] = ok ? (float)last[1 + nq + i] : NAN;
  }
  const mjtNum* end = st + (size_t)(j->nstep - 1) * nstate;
  const mjtNum* prev = j->nstep > 1 ? st + (size_t)(j->nstep - 2) * nstate + 1 + nq : v;
  for (int i = 0; i < nv; i++) warm_end[i] = (end[1 + nq + i] - prev[i]) / j->dt;
  mjtNum qa[512], va[512];  // the last step's qpos / qvel, NaN where not ok
  for (int i = 0; i < nq; i++) qa[i] = ok ? end[1 + i] : NAN;
  for (int i = 0; i < nv; i++) va[i] = ok ? end[1 + nq + i] : NAN;
  split(qa, out, out + nq, nq);
  split(va, out + 2 * nq, out + 2 * nq + nv, nv);
  split(warm_end, out + 2 * nq + 2 * nv, out + 2 * nq + 3 * nv, nv);
}

// Claims worlds until none is left. Worker `id` steps on data d[id].
static void work(Job* j, int id) {
  for (;;) {
    int r = atomic_fetch_add(&j->next, 1);
    if (r >= j->nroll) break;
    if (j->packed) {
      packed_world(j, j->d[id], r);
    } else {
      run_world(j, j->d[id], r);
    }
  }
}

// A pool of helper threads that sleep between calls. A call publishes its job, works on it
// itself, then withdraws it and waits only for the helpers that took it: a helper the
// scheduler wakes late finds nothing and sleeps again (on a loaded machine the caller may
// do most of the worlds itself, rather than wait for a thread to start).
enum { MAX_THREADS = 256 };
static pthread_mutex_t call_mu = PTHREAD_MUTEX_INITIALIZER;  // one call at a time
static pthread_mutex_t mu = PTHREAD_MUTEX_INITIALIZER;
static pthread_cond_t cv_work = PTHREAD_COND_INITIALIZER;
static pthread_cond_t cv_done = PTHREAD_COND_INITIALIZER;
static Job* current = NULL;  // the published job, or NULL
static unsigned long generation = 0;  // bumped per published job
static int nhelpers = 0;  // helpers started (ids 1..nhelpers)
static int active = 0;  // helpers working on the current job
static int nallowed = 0;  // helpers the current call may use (its nthread - 1)

static void* helper(void* arg) {
  int id = (int)(intptr_t)arg;
  unsigned long seen = 0;
  pthread_mutex_lock(&mu);
  for (;;) {
    while (current == NULL || generation == seen || id > nallowed) {
      if (current != NULL) seen = generation;  // not for this helper: skip it
      pthread_cond_wait(&cv_work, &mu);
    }
    seen = generation;
    Job* j = current;
    active++;
    pthread_mutex_unlock(&mu);
    work(j, id);
    pthread_mutex_lock(&mu);
    if (--active == 0) pthread_cond_signal(&cv_done);
  }
  return NULL;
}

static void reset_after_fork(void) {  // the child has none of the parent's helpers
  pthread_mutex_init(&call_mu, NULL);
  pthread_mutex_init(&mu, NULL);
  pthread_cond_init(&cv_work, NULL);
  pthread_cond_init(&cv_done, NULL);
  current = NULL;
  nhelpers = active = nallowed = 0;
}

static int run_job(Job* job, int nthread) {
  static int atfork = 0;
  int nroll = job->nroll;
  if (nthread > nroll) nthread = nroll;
  if (nthread > MAX_THREADS) nthread = MAX_THREADS;
  if (nthread < 1) nthread = 1;
  pthread_mutex_lock(&call_mu);
  pthread_mutex_lock(&mu);
  if (!atfork) {
    pthread_atfork(NULL, NULL, reset_after_fork);
    atfork = 1;
  }
  while (nhelpers < nthread - 1) {
    pthread_t t;
    if (pthread_create(&t, NULL, helper, (void*)(intptr_t)(nhelpers + 1)) != 0) break;
    pthread_detach(t);
    nhelpers++;
  }
  if (nthread > 1) {
    nallowed = nthread - 1;
    current = job;
    generation++;
    pthread_cond_broadcast(&cv_work);
  }
  pthread_mutex_unlock(&mu);
  work(job, 0);
  pthread_mutex_lock(&mu);
  current = NULL;
  while (active > 0) pthread_cond_wait(&cv_done, &mu);
  int n = nhelpers;
  pthread_mutex_unlock(&mu);
  pthread_mutex_unlock(&call_mu);
  return n;
}

// Runs nroll worlds for nstep physics steps on up to nthread threads (the caller's among
// them); m: nroll models, d: nthread datas; state0 (nroll x nstate), warm0 (nroll x nv), ctrl
// (nroll x nstep x nu) in; state (nroll x nstep x nstate), sens (nroll x nstep x nsensordata)
// out. Returns the number of helper threads the pool holds.
int eetg_rollout(const mjModel* const* m, mjData* const* d, int nthread, int nroll, int nstep,
                 int call_steps, const mjtNum* state0, const mjtNum* warm0, const mjtNum* ctrl,
                 mjtNum* state, mjtNum* sens, mjtNum dt) {
  Job job = {m, d, nroll, nstep, call_steps, (mjtNum*)state0, (mjtNum*)warm0, (mjtNum*)ctrl,
             state, sens, dt, NULL, 0};
  return run_job(&job, nthread);
}

// CPhysics.step_packed: nroll worlds (models m, one per row of x) for nsteps control steps
// of `substeps` physics steps each, from and into the packed float32 rows of
// rollout_c._physics_call; state0, warm0, ctrl, state and sens are scratch (nroll rows each,
// sized as for eetg_rollout); sens comes back for numpy's torque sums.
int eetg_step_packed(const mjModel* const* m, mjData* const* d, int nthread, int nroll,
                     int nsteps, int substeps, int call_steps, int nu, const float* x, int n_in,
                     float* out, int n_out, const mjtNum* template_state, mjtNum t0, mjtNum dt,
                     mjtNum* state0, mjtNum* warm0, mjtNum* ctrl, mjtNum* state, mjtNum* sens) {
  Packed packed = {x, out, template_state, nu, substeps, nu, n_in, n_out, t0};
  Job job = {m, d, nroll, nsteps * substeps, call_steps, state0, warm0, ctrl, state, sens, dt,
             &packed, 0};
  return run_job(&job, nthread);
}
