/* One control step of N envs, each with its own mjModel, on a small persistent thread pool.

   Why this exists (mujoco.rollout does the same physics): stepped one control step per call, as
   training must, every env's mjModel (~94 kB, one per env for its own tile friction, masses and gains)
   is read cold from the cache at each call, and with 2 substeps per control step that cost ~15-20 % of
   the physics (benchmarks/README.md, session 24). This loop issues software prefetches for the next
   env's model while the current env steps, which rollout does not. The physics calls are rollout's,
   in rollout's order (mj_setState, zero warm start, ctrl, mj_step; stop an env at its first warning),
   so the states are bit-identical to mujoco.rollout's (tests/test_sim_native.py).

   Threads: the caller's thread works too; nthread-1 workers wait on a condition variable between calls.
   Envs are handed out in chunks by an atomic counter, so a slow env does not leave a core idle. */

#include <mujoco/mujoco.h>
#include <pthread.h>
#include <stdatomic.h>
#include <stdlib.h>
#include <string.h>

typedef struct {
  const mjModel* const* models;
  mjData* const* datas;        /* one per thread */
  int nenv, nstep, chunk;
  const mjtNum* state0;        /* (nenv, nstate) FULLPHYSICS */
  const mjtNum* ctrl;          /* (nenv, nstep, nu) */
  mjtNum* state_out;           /* (nenv, nstate) after the last substep */
  mjtNum* sens_out;            /* (nenv, nsensordata) after the last substep */
  atomic_int next;             /* first env not yet handed out */
} Job;

typedef struct {
  int nthread;
  pthread_t* workers;
  pthread_mutex_t mutex;
  pthread_cond_t start, done;
  unsigned long generation;    /* bumped once per call: workers run when it changes */
  int running;                 /* workers still busy with the current call */
  int stop;
  Job job;
} Pool;

static void prefetch_model(const mjModel* m) {
  /* every array of an mjModel lives in one buffer */
  const char* b = (const char*)m->buffer;
  for (size_t off = 0; off < (size_t)m->nbuffer; off += 64) __builtin_prefetch(b + off, 0, 3);
}

static void step_env(const Job* job, int r, mjData* d) {
  const mjModel* m = job->models[r];
  size_t nstate = (size_t)mj_stateSize(m, mjSTATE_FULLPHYSICS);
  size_t nu = (size_t)m->nu, ns = (size_t)m->nsensordata;
  /* what rollout resets per env when mocap and equality state are not part of the control */
  for (int i = 0; i < m->nbody; i++) {
    int id = m->body_mocapid[i];
    if (id >= 0) {
      mju_copy3(d->mocap_pos + 3*id, m->body_pos + 3*i);
      mju_copy4(d->mocap_quat + 4*id, m->body_quat + 4*i);
    }
  }
  for (int i = 0; i < m->neq; i++) d->eq_active[i] = m->eq_active0[i];
  mj_setState(m, d, job->state0 + r*nstate, mjSTATE_FULLPHYSICS);
  mju_zero(d->qacc_warmstart, m->nv);
  for (int i = 0; i < mjNWARNING; i++) d->warning[i].number = 0;
  for (int t = 0; t < job->nstep; t++) {
    int warned = 0;
    for (int i = 0; i < mjNWARNING; i++) warned |= d->warning[i].number != 0;
    if (warned) break;   /* as rollout: an env that warned keeps its state for the rest of the call */
    mju_copy(d->ctrl, job->ctrl + ((size_t)r*job->nstep + t)*nu, nu);
    mj_step(m, d);
  }
  mj_getState(m, d, job->state_out + r*nstate, mjSTATE_FULLPHYSICS);
  mju_copy(job->sens_out + r*ns, d->sensordata, ns);
}

static void work(Job* job, int tid) {
  mjData* d = job->datas[tid];
  const mjModel* m0 = job->models[0];
  mju_zero(d->qfrc_applied, m0->nv);
  mju_zero(d->xfrc_applied, 6*m0->nbody);
  int begin = atomic_fetch_add(&job->next, job->chunk);
  while (begin < job->nenv) {
    int end = begin + job->chunk < job->nenv ? begin + job->chunk : job->nenv;
    int following = job->nenv;
    for (int r = begin; r < end; r++) {
      if (r + 1 < end) {
        prefetch_model(job->models[r + 1]);
      } else {   /* claim the next chunk now, so that its first model is on its way too */
        following = atomic_fetch_add(&job->next, job->chunk);
        if (following < job->nenv) prefetch_model(job->models[following]);
      }
      step_env(job, r, d);
    }
    begin = following;
  }
}

static void* worker_main(void* arg) {
  Pool* pool = ((void**)arg)[0];
  int tid = (int)(size_t)((void**)arg)[1];
  free(arg);
  unsigned long seen = 0;
  for (;;) {
    pthread_mutex_lock(&pool->mutex);
    while (pool->generation == seen && !pool->stop) pthread_cond_wait(&pool->start, &pool->mutex);
    if (pool->stop) {
      pthread_mutex_unlock(&pool->mutex);
      return NULL;
    }
    seen = pool->generation;
    pthread_mutex_unlock(&pool->mutex);
    work(&pool->job, tid);
    pthread_mutex_lock(&pool->mutex);
    if (--pool->running == 0) pthread_cond_signal(&pool->done);
    pthread_mutex_unlock(&pool->mutex);
  }
}

void* woi_pool_create(int nthread) {
  Pool* pool = calloc(1, sizeof(Pool));
  if (!pool) return NULL;
  pool->nthread = nthread < 1 ? 1 : nthread;
  pthread_mutex_init(&pool->mutex, NULL);
  pthread_cond_init(&pool->start, NULL);
  pthread_cond_init(&pool->done, NULL);
  pool->workers = calloc(pool->nthread, sizeof(pthread_t));
  for (int t = 1; t < pool->nthread; t++) {
    void** arg = malloc(2 * sizeof(void*));
    arg[0] = pool;
    arg[1] = (void*)(size_t)t;
    pthread_create(&pool->workers[t], NULL, worker_main, arg);
  }
  return pool;
}

void woi_pool_destroy(void* handle) {
  Pool* pool = handle;
  if (!pool) return;
  pthread_mutex_lock(&pool->mutex);
  pool->stop = 1;
  pthread_cond_broadcast(&pool->start);
  pthread_mutex_unlock(&pool->mutex);
  for (int t = 1; t < pool->nthread; t++) pthread_join(pool->workers[t], NULL);
  pthread_cond_destroy(&pool->start);
  pthread_cond_destroy(&pool->done);
  pthread_mutex_destroy(&pool->mutex);
  free(pool->workers);
  free(pool);
}

/* Step envs [0, nenv) by nstep substeps each. datas holds pool->nthread mjData. Blocks until done. */
void woi_pool_step(void* handle, const mjModel* const* models, mjData* const* datas, int nenv, int nstep,
                   const mjtNum* state0, const mjtNum* ctrl, mjtNum* state_out, mjtNum* sens_out, int chunk) {
  Pool* pool = handle;
  Job* job = &pool->job;
  if (nenv < 1 || nstep < 1) return;
  job->models = models;
  job->datas = datas;
  job->nenv = nenv;
  job->nstep = nstep;
  job->chunk = chunk < 1 ? 1 : chunk;
  job->state0 = state0;
  job->ctrl = ctrl;
  job->state_out = state_out;
  job->sens_out = sens_out;
  atomic_store(&job->next, 0);
  int helpers = pool->nthread - 1;
  if (helpers > 0) {
    pthread_mutex_lock(&pool->mutex);
    pool->running = helpers;
    pool->generation++;
    pthread_cond_broadcast(&pool->start);
    pthread_mutex_unlock(&pool->mutex);
  }
  work(job, 0);
  if (helpers > 0) {
    pthread_mutex_lock(&pool->mutex);
    while (pool->running > 0) pthread_cond_wait(&pool->done, &pool->mutex);
    pthread_mutex_unlock(&pool->mutex);
  }
}
