/*
 * delta_rt: the 1.1 kHz loop's DDS path in C, below rclpy.
 *
 * rclpy's Python path (executor or a Python wait-set loop, message objects converted on
 * every take and publish) measured ~420 us of round trip at p50 and 95 % of answers within
 * one 0.91 ms sample period on these 2-core machines, before any work was done. This file
 * waits, takes and publishes serialized (CDR) messages through rcl directly, on
 * subscriptions and publishers that rclpy created (their rcl handles come from rclpy's
 * `.handle.pointer`), so the nodes stay ordinary rclpy nodes with the same topics, types
 * and QoS. Two ways to use a channel (one subscription):
 *
 *   - rt_channel_next(): the calling thread waits in rcl_wait (the Python caller goes
 *     through ctypes, which releases the GIL) and takes the next message;
 *   - rt_channel_start_thread(): a C thread takes every message as it arrives, stamps it
 *     with CLOCK_MONOTONIC, keeps the newest and a log of (seq, arrival) for timing, and
 *     wakes anyone in rt_channel_wait_seq(). No Python runs on that thread.
 *
 * Loaded with ctypes (no CPython API): see delta_control/rt.py.
 */
#define _GNU_SOURCE
#include <errno.h>
#include <pthread.h>
#include <sched.h>
#include <signal.h>
#include <sys/syscall.h>
#include <unistd.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "rcl/allocator.h"
#include "rcl/context.h"
#include "rcl/error_handling.h"
#include "rcl/publisher.h"
#include "rcl/subscription.h"
#include "rcl/wait.h"
#include "rmw/types.h"
#include "rcutils/types/uint8_array.h"

#define RT_ERR_LEN 1200
#define RT_WAIT_SLICE_NS 20000000LL /* stop requests are seen within 20 ms */

typedef struct rt_channel
{
  rcl_context_t * context;
  rcl_subscription_t * subscription;
  rcl_wait_set_t wait_set;
  rcl_serialized_message_t msg;
  rcl_allocator_t allocator;
  long seq_offset; /* byte offset of a little-endian uint64 sequence number, or -1 */
  char error[RT_ERR_LEN];

  /* listener mode: taken in the middleware's thread (rcl on-new-message callback) */
  int listening;
  void (*handler)(void * user, const uint8_t * buf, size_t len, int64_t arrival_ns);
  void * handler_user;
  uint64_t read_count; /* rt_channel_next_listened: the count already handed out */
  uint64_t listen_errors;

  /* background-thread mode */
  pthread_t thread;
  int thread_started;
  int thread_running;
  volatile int stop;
  int fifo_priority;
  pthread_mutex_t mutex;
  pthread_cond_t cond;
  uint8_t * latest;
  size_t latest_len;
  size_t capacity;
  int64_t latest_arrival_ns;
  uint64_t latest_seq;
  uint64_t count;
  uint64_t oversize;
  /* arrival log: a ring of (seq, arrival ns); drained by the owner */
  uint64_t * log_seq;
  int64_t * log_ns;
  size_t log_slots;
  size_t log_head; /* next write */
  size_t log_tail; /* next read */
  uint64_t log_dropped;
} rt_channel;

int64_t rt_now_ns(void)
{
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return (int64_t)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}

static void set_error(rt_channel * ch, const char * what)
{
  if (rcl_error_is_set()) {
    snprintf(ch->error, RT_ERR_LEN, "%s: %s", what, rcl_get_error_string().str);
    rcl_reset_error();
  } else {
    snprintf(ch->error, RT_ERR_LEN, "%s", what);
  }
}

const char * rt_channel_error(const rt_channel * ch)
{
  return ch->error;
}

void rt_channel_destroy(rt_channel * ch);

/* Create a channel on an rclpy subscription; NULL on failure (err filled). */
rt_channel * rt_channel_create(
  void * context, void * subscription, size_t capacity, long seq_offset, size_t log_slots,
  char * err, size_t err_len)
{
  rt_channel * ch = calloc(1, sizeof(rt_channel));
  if (ch == NULL) {
    snprintf(err, err_len, "out of memory");
    return NULL;
  }
  ch->context = (rcl_context_t *)context;
  ch->subscription = (rcl_subscription_t *)subscription;
  ch->allocator = rcl_get_default_allocator();
  ch->seq_offset = seq_offset;
  ch->capacity = capacity;
  ch->wait_set = rcl_get_zero_initialized_wait_set();
  if (rcl_wait_set_init(&ch->wait_set, 1, 0, 0, 0, 0, 0, ch->context, ch->allocator) !=
    RCL_RET_OK)
  {
    set_error(ch, "rcl_wait_set_init");
    snprintf(err, err_len, "%s", ch->error);
    free(ch);
    return NULL;
  }
  ch->msg = rcutils_get_zero_initialized_uint8_array();
  if (rcutils_uint8_array_init(&ch->msg, capacity, &ch->allocator) != RCUTILS_RET_OK) {
    snprintf(err, err_len, "cannot allocate a %zu-byte message buffer", capacity);
    if (rcl_wait_set_fini(&ch->wait_set) != RCL_RET_OK) {
    rcl_reset_error();
  }
    free(ch);
    return NULL;
  }
  ch->latest = calloc(capacity, 1);
  ch->log_slots = log_slots > 0 ? log_slots : 1;
  ch->log_seq = calloc(ch->log_slots, sizeof(uint64_t));
  ch->log_ns = calloc(ch->log_slots, sizeof(int64_t));
  pthread_mutex_init(&ch->mutex, NULL);
  pthread_cond_init(&ch->cond, NULL);
  if (ch->latest == NULL || ch->log_seq == NULL || ch->log_ns == NULL) {
    snprintf(err, err_len, "out of memory");
    rt_channel_destroy(ch);
    return NULL;
  }
  return ch;
}

static uint64_t read_seq(const rt_channel * ch, const uint8_t * buf, size_t len)
{
  uint64_t seq = 0;
  if (ch->seq_offset >= 0 && (size_t)ch->seq_offset + 8 <= len) {
    memcpy(&seq, buf + ch->seq_offset, 8); /* CDR little endian on x86/ARM hosts */
  }
  return seq;
}

/* Wait up to timeout_ns for a message. Returns 1 ready, 0 timeout, -1 error. */
static int wait_ready(rt_channel * ch, int64_t timeout_ns)
{
  if (rcl_wait_set_clear(&ch->wait_set) != RCL_RET_OK) {
    set_error(ch, "rcl_wait_set_clear");
    return -1;
  }
  if (rcl_wait_set_add_subscription(&ch->wait_set, ch->subscription, NULL) != RCL_RET_OK) {
    set_error(ch, "rcl_wait_set_add_subscription");
    return -1;
  }
  rcl_ret_t ret = rcl_wait(&ch->wait_set, timeout_ns);
  if (ret == RCL_RET_TIMEOUT) {
    return 0;
  }
  if (ret != RCL_RET_OK) {
    set_error(ch, "rcl_wait");
    return -1;
  }
  return ch->wait_set.subscriptions[0] != NULL ? 1 : 0;
}

/* Take one serialized message into ch->msg. Returns 1 taken, 0 none, -1 error. */
static int take_one(rt_channel * ch)
{
  rmw_message_info_t info = rmw_get_zero_initialized_message_info();
  rcl_ret_t ret = rcl_take_serialized_message(ch->subscription, &ch->msg, &info, NULL);
  if (ret == RCL_RET_SUBSCRIPTION_TAKE_FAILED) {
    return 0;
  }
  if (ret != RCL_RET_OK) {
    set_error(ch, "rcl_take_serialized_message");
    return -1;
  }
  return 1;
}

/*
 * Caller-thread mode: wait up to timeout_ns and take the next message into buf.
 * Returns its length, 0 on timeout, -1 on error (rt_channel_error), -2 when the message
 * is larger than cap (it is dropped).
 */
long rt_channel_next(
  rt_channel * ch, uint8_t * buf, size_t cap, int64_t timeout_ns, int64_t spin_ns,
  int64_t * arrival_ns)
{
  int64_t start = rt_now_ns();
  int64_t deadline = start + timeout_ns;
  int64_t spin_until = start + spin_ns;
  for (;;) {
    int got = take_one(ch);
    if (got < 0) {
      return -1;
    }
    if (got == 1) {
      if (arrival_ns != NULL) {
        *arrival_ns = rt_now_ns();
      }
      size_t len = ch->msg.buffer_length;
      if (len > cap) {
        return -2;
      }
      memcpy(buf, ch->msg.buffer, len);
      return (long)len;
    }
    int64_t now = rt_now_ns();
    int64_t left = deadline - now;
    if (left <= 0) {
      return 0;
    }
    if (now < spin_until) {
      continue; /* poll: no thread wake-up on the way in */
    }
    int ready = wait_ready(ch, left);
    if (ready < 0) {
      return -1;
    }
  }
}

/* Wait on cond (mutex held) for at most left_ns; ETIMEDOUT or 0. */
static int timed_wait(pthread_cond_t * cond, pthread_mutex_t * mutex, int64_t left_ns)
{
  struct timespec abs_ts;
  /* pthread_cond_timedwait takes CLOCK_REALTIME by default */
  clock_gettime(CLOCK_REALTIME, &abs_ts);
  int64_t t = (int64_t)abs_ts.tv_sec * 1000000000LL + abs_ts.tv_nsec + left_ns;
  abs_ts.tv_sec = t / 1000000000LL;
  abs_ts.tv_nsec = t % 1000000000LL;
  return pthread_cond_timedwait(cond, mutex, &abs_ts);
}

/* Wait on the channel's condition (its mutex held) for at most left_ns. */
static void wait_cond(rt_channel * ch, int64_t left_ns)
{
  timed_wait(&ch->cond, &ch->mutex, left_ns);
}

/* Keep the message just taken (ch->msg) as the newest, log its arrival, wake waiters. */
static void stash(rt_channel * ch, int64_t now)
{
  size_t len = ch->msg.buffer_length;
  uint64_t seq = read_seq(ch, ch->msg.buffer, len);
  pthread_mutex_lock(&ch->mutex);
  if (len <= ch->capacity) {
    memcpy(ch->latest, ch->msg.buffer, len);
    ch->latest_len = len;
    ch->latest_arrival_ns = now;
    ch->latest_seq = seq;
    ch->count++;
  } else {
    ch->oversize++;
  }
  size_t next = (ch->log_head + 1) % ch->log_slots;
  if (next == ch->log_tail) {
    ch->log_tail = (ch->log_tail + 1) % ch->log_slots;
    ch->log_dropped++;
  }
  ch->log_seq[ch->log_head] = seq;
  ch->log_ns[ch->log_head] = now;
  ch->log_head = next;
  pthread_cond_broadcast(&ch->cond);
  pthread_mutex_unlock(&ch->mutex);
}

static void * channel_thread(void * arg)
{
  rt_channel * ch = (rt_channel *)arg;
  if (ch->fifo_priority > 0) {
    struct sched_param sp = {.sched_priority = ch->fifo_priority};
    int rc = pthread_setschedparam(pthread_self(), SCHED_FIFO, &sp);
    if (rc != 0) {
      ch->fifo_priority = -rc;
    }
  }
  while (!ch->stop) {
    int got = take_one(ch);
    if (got < 0) {
      break;
    }
    if (got == 0) {
      int ready = wait_ready(ch, RT_WAIT_SLICE_NS);
      if (ready < 0) {
        break;
      }
      continue;
    }
    stash(ch, rt_now_ns());
  }
  pthread_mutex_lock(&ch->mutex);
  ch->thread_running = 0;
  pthread_cond_broadcast(&ch->cond);
  pthread_mutex_unlock(&ch->mutex);
  return NULL;
}

/*
 * Listener mode: rcl's on-new-message callback runs in the middleware's own receive
 * thread (Fast DDS's shared-memory or UDP listener) as the message is delivered; it
 * takes every message there, stamps it, keeps it as the newest, logs it and wakes anyone
 * waiting, then hands it to `handler` (if any) on that same thread. Compared with a
 * thread of ours woken through the wait set, it saves one thread wake-up per message.
 * The handler must be short and must not block: it holds up the middleware's delivery.
 */
static void on_new_message(const void * user_data, size_t number_of_events)
{
  (void)number_of_events;
  rt_channel * ch = (rt_channel *)user_data;
  /* The process's SIGINT/SIGTERM must reach the main thread, whose executor turns them
   * into a clean shutdown: block them in the middleware's threads, once per thread (never
   * in the main thread, where rmw runs this callback for messages already waiting when
   * the callback is set). */
  static __thread int signals_blocked = 0;
  if (!signals_blocked && (pid_t)syscall(SYS_gettid) != getpid()) {
    sigset_t set;
    sigemptyset(&set);
    sigaddset(&set, SIGINT);
    sigaddset(&set, SIGTERM);
    pthread_sigmask(SIG_BLOCK, &set, NULL);
    signals_blocked = 1;
  }
  for (;;) {
    int got = take_one(ch);
    if (got <= 0) {
      if (got < 0) {
        pthread_mutex_lock(&ch->mutex);
        ch->listen_errors++;
        pthread_mutex_unlock(&ch->mutex);
      }
      return;
    }
    int64_t now = rt_now_ns();
    stash(ch, now);
    if (ch->handler != NULL && ch->msg.buffer_length <= ch->capacity) {
      ch->handler(ch->handler_user, ch->msg.buffer, ch->msg.buffer_length, now);
    }
  }
}

/* Take messages in the middleware's thread from now on (handler may be NULL). 0 or -1. */
int rt_channel_listen(
  rt_channel * ch, void (*handler)(void *, const uint8_t *, size_t, int64_t), void * user)
{
  if (ch->thread_started || ch->listening) {
    snprintf(ch->error, RT_ERR_LEN, "channel already has a reader");
    return -1;
  }
  ch->handler = handler;
  ch->handler_user = user;
  pthread_mutex_lock(&ch->mutex);
  ch->thread_running = 1; /* rt_channel_wait_seq waits while messages can come */
  pthread_mutex_unlock(&ch->mutex);
  ch->listening = 1;
  if (rcl_subscription_set_on_new_message_callback(ch->subscription, on_new_message, ch) !=
    RCL_RET_OK)
  {
    ch->listening = 0;
    set_error(ch, "rcl_subscription_set_on_new_message_callback");
    return -1;
  }
  return 0;
}

/* rcl errors seen by the listener since the start (the message was dropped). */
uint64_t rt_channel_listen_errors(rt_channel * ch)
{
  pthread_mutex_lock(&ch->mutex);
  uint64_t n = ch->listen_errors;
  pthread_mutex_unlock(&ch->mutex);
  return n;
}

/*
 * Listener mode: wait up to timeout_ns for a message newer than the last one this call
 * returned and copy the newest into buf (older ones not handed out are skipped: the
 * count tells how many). Returns its length, 0 on timeout, -2 if larger than cap.
 */
long rt_channel_next_listened(
  rt_channel * ch, uint8_t * buf, size_t cap, int64_t timeout_ns, int64_t * arrival_ns,
  uint64_t * count)
{
  int64_t deadline_ns = rt_now_ns() + timeout_ns;
  long len = 0;
  pthread_mutex_lock(&ch->mutex);
  for (;;) {
    if (ch->count > ch->read_count) {
      if (ch->latest_len > cap) {
        len = -2;
      } else {
        memcpy(buf, ch->latest, ch->latest_len);
        len = (long)ch->latest_len;
      }
      ch->read_count = ch->count;
      if (arrival_ns != NULL) {
        *arrival_ns = ch->latest_arrival_ns;
      }
      break;
    }
    int64_t left = deadline_ns - rt_now_ns();
    if (left <= 0) {
      break;
    }
    wait_cond(ch, left);
  }
  if (count != NULL) {
    *count = ch->count;
  }
  pthread_mutex_unlock(&ch->mutex);
  return len;
}

/* Start the background thread (fifo_priority > 0: SCHED_FIFO). 0 ok, -1 error. */
int rt_channel_start_thread(rt_channel * ch, int fifo_priority)
{
  if (ch->thread_started || ch->listening) {
    snprintf(ch->error, RT_ERR_LEN, "channel already has a reader");
    return -1;
  }
  ch->stop = 0;
  ch->fifo_priority = fifo_priority;
  ch->thread_running = 1;
  int rc = pthread_create(&ch->thread, NULL, channel_thread, ch);
  if (rc == 0) {
    ch->thread_started = 1;
  } else {
    ch->thread_running = 0;
    snprintf(ch->error, RT_ERR_LEN, "pthread_create: %s", strerror(rc));
    return -1;
  }
  return 0;
}

/* The scheduling result of the thread: the priority, 0 none, or -errno if refused. */
int rt_channel_thread_priority(const rt_channel * ch)
{
  return ch->fifo_priority;
}

/* 1 while the background thread runs (0 after stop or after an rcl error). */
int rt_channel_thread_alive(rt_channel * ch)
{
  pthread_mutex_lock(&ch->mutex);
  int alive = ch->thread_running;
  pthread_mutex_unlock(&ch->mutex);
  return alive;
}

/* Copy the newest message; returns its length (0: none yet). */
size_t rt_channel_latest(
  rt_channel * ch, uint8_t * buf, size_t cap, int64_t * arrival_ns, uint64_t * count)
{
  pthread_mutex_lock(&ch->mutex);
  size_t len = ch->latest_len <= cap ? ch->latest_len : 0;
  if (len > 0) {
    memcpy(buf, ch->latest, len);
  }
  if (arrival_ns != NULL) {
    *arrival_ns = ch->latest_arrival_ns;
  }
  if (count != NULL) {
    *count = ch->count;
  }
  pthread_mutex_unlock(&ch->mutex);
  return len;
}

/* Move up to max logged (seq, arrival) pairs out; returns how many. */
size_t rt_channel_drain(rt_channel * ch, uint64_t * seqs, int64_t * arrivals, size_t max)
{
  size_t n = 0;
  pthread_mutex_lock(&ch->mutex);
  while (n < max && ch->log_tail != ch->log_head) {
    seqs[n] = ch->log_seq[ch->log_tail];
    arrivals[n] = ch->log_ns[ch->log_tail];
    ch->log_tail = (ch->log_tail + 1) % ch->log_slots;
    n++;
  }
  pthread_mutex_unlock(&ch->mutex);
  return n;
}

uint64_t rt_channel_log_dropped(rt_channel * ch)
{
  pthread_mutex_lock(&ch->mutex);
  uint64_t d = ch->log_dropped;
  pthread_mutex_unlock(&ch->mutex);
  return d;
}

/* Wait until the newest message has seq >= want (1), or timeout / thread end (0). */
int rt_channel_wait_seq(rt_channel * ch, uint64_t want, int64_t timeout_ns)
{
  int64_t deadline_ns = rt_now_ns() + timeout_ns;
  pthread_mutex_lock(&ch->mutex);
  int ok = 0;
  for (;;) {
    if (ch->count > 0 && ch->latest_seq >= want) {
      ok = 1;
      break;
    }
    if (!ch->thread_running) {
      break;
    }
    int64_t left = deadline_ns - rt_now_ns();
    if (left <= 0) {
      break;
    }
    wait_cond(ch, left);
  }
  pthread_mutex_unlock(&ch->mutex);
  return ok;
}

/* Stop the background thread (if any) and free the channel. */
void rt_channel_destroy(rt_channel * ch)
{
  if (ch == NULL) {
    return;
  }
  if (ch->thread_started) {
    ch->stop = 1;
    pthread_join(ch->thread, NULL);
  }
  if (ch->listening) {
    /* rmw serializes this with a running callback: none runs after it returns */
    if (rcl_subscription_set_on_new_message_callback(ch->subscription, NULL, NULL) !=
      RCL_RET_OK)
    {
      rcl_reset_error();
    }
    ch->listening = 0;
  }
  if (rcl_wait_set_fini(&ch->wait_set) != RCL_RET_OK) {
    rcl_reset_error();
  }
  if (rcutils_uint8_array_fini(&ch->msg) != RCUTILS_RET_OK) {
    rcl_reset_error();
  }
  pthread_mutex_destroy(&ch->mutex);
  pthread_cond_destroy(&ch->cond);
  free(ch->latest);
  free(ch->log_seq);
  free(ch->log_ns);
  free(ch);
}

/* Publish len serialized (CDR) bytes on an rclpy publisher. 0 ok, -1 error (err filled). */
int rt_publish(void * publisher, const uint8_t * buf, size_t len, char * err, size_t err_len)
{
  rcl_serialized_message_t msg = rcutils_get_zero_initialized_uint8_array();
  msg.buffer = (uint8_t *)buf;
  msg.buffer_length = len;
  msg.buffer_capacity = len;
  msg.allocator = rcl_get_default_allocator();
  if (rcl_publish_serialized_message((const rcl_publisher_t *)publisher, &msg, NULL) !=
    RCL_RET_OK)
  {
    if (rcl_error_is_set()) {
      snprintf(err, err_len, "rcl_publish_serialized_message: %s", rcl_get_error_string().str);
      rcl_reset_error();
    } else {
      snprintf(err, err_len, "rcl_publish_serialized_message failed");
    }
    return -1;
  }
  return 0;
}

/* SCHED_FIFO at `priority` for the calling thread (0: back to SCHED_OTHER). 0 or errno. */
int rt_set_thread_fifo(int priority)
{
  struct sched_param sp = {.sched_priority = priority};
  int rc = pthread_setschedparam(pthread_self(), priority > 0 ? SCHED_FIFO : SCHED_OTHER, &sp);
  return rc;
}

/*
 * A listener handler for the transport benchmark (delta_bringup.pingpong --path rt_c):
 * answers a HardwareState with a HardwareCommand echoing its seq and stamp, published
 * on the rcl publisher `user`, without Python: what the middleware alone costs.
 */
void rt_echo_handler(void * user, const uint8_t * buf, size_t len, int64_t arrival_ns)
{
  (void)arrival_ns;
  uint8_t out[56] = {0x00, 0x01, 0x00, 0x00};
  if (len < 20) {
    return;
  }
  memcpy(out + 4, buf + 4, 16); /* seq (u64), stamp sec (i32), nanosec (u32) */
  char err[256];
  if (rt_publish(user, out, sizeof(out), err, sizeof(err)) != 0) {
    rcl_reset_error();
  }
}

/*
 * A compiled controller answering in the middleware's thread (delta_control/native_loop.py):
 * a listener handler that hands each message to `step` (a numba cfunc) under a mutex the
 * Python side takes around its commands, publishes the answer `step` wrote, then queues the
 * step's record (an array of doubles whose first is a flag word; 0: nothing to queue) for
 * a Python thread that publishes the slower topics. The record's second double gets the
 * nanoseconds from the handler's entry to the command published. No Python runs here.
 */
typedef int64_t (*rt_step_fn)(void * table, const uint8_t * in, size_t len, uint8_t * out);

#define RT_NATIVE_OUT 256
#define RT_NATIVE_RECORD_MAX 512

typedef struct rt_native
{
  pthread_mutex_t lock; /* held during a step and by Python around a command */
  rt_step_fn step;
  void * table;
  void * publisher;
  const double * record; /* the step's record (inside the table's arrays) */
  size_t record_len;
  /* queue of records for Python */
  pthread_mutex_t queue_mutex;
  pthread_cond_t queue_cond;
  double * ring;
  size_t slots;
  uint64_t written;
  uint64_t read;
  uint64_t dropped;
  uint64_t steps;
  uint64_t rejected; /* messages the step refused (wrong size) */
  uint64_t publish_errors;
  char error[RT_ERR_LEN];
} rt_native;

rt_native * rt_native_create(
  void * step, void * table, void * publisher, const double * record, size_t record_len,
  size_t slots)
{
  if (step == NULL || table == NULL || publisher == NULL || record == NULL ||
    record_len < 2 || record_len > RT_NATIVE_RECORD_MAX || slots < 1)
  {
    return NULL;
  }
  rt_native * n = calloc(1, sizeof(rt_native));
  if (n == NULL) {
    return NULL;
  }
  n->ring = calloc(slots * record_len, sizeof(double));
  if (n->ring == NULL) {
    free(n);
    return NULL;
  }
  n->step = (rt_step_fn)step;
  n->table = table;
  n->publisher = publisher;
  n->record = record;
  n->record_len = record_len;
  n->slots = slots;
  pthread_mutex_init(&n->lock, NULL);
  pthread_mutex_init(&n->queue_mutex, NULL);
  pthread_cond_init(&n->queue_cond, NULL);
  return n;
}

/* The rt_channel_listen handler; `user` is the rt_native. */
void rt_native_handler(void * user, const uint8_t * buf, size_t len, int64_t arrival_ns)
{
  (void)arrival_ns;
  rt_native * n = (rt_native *)user;
  uint8_t out[RT_NATIVE_OUT];
  double rec[RT_NATIVE_RECORD_MAX];
  pthread_mutex_lock(&n->lock);
  int64_t t0 = rt_now_ns();
  int64_t out_len = n->step(n->table, buf, len, out);
  int queue = out_len > 0 && n->record[0] != 0.0;
  if (queue) {
    memcpy(rec, n->record, n->record_len * sizeof(double));
  }
  n->steps++;
  if (out_len <= 0) {
    n->rejected++;
  }
  pthread_mutex_unlock(&n->lock);
  if (out_len > 0 && out_len <= RT_NATIVE_OUT) {
    if (rt_publish(n->publisher, out, (size_t)out_len, n->error, RT_ERR_LEN) != 0) {
      n->publish_errors++;
    }
  }
  if (!queue) {
    return;
  }
  rec[1] = (double)(rt_now_ns() - t0); /* receipt to command published */
  pthread_mutex_lock(&n->queue_mutex);
  if (n->written - n->read >= n->slots) { /* full: drop the oldest */
    n->read++;
    n->dropped++;
  }
  memcpy(n->ring + (n->written % n->slots) * n->record_len, rec, n->record_len * sizeof(double));
  n->written++;
  pthread_cond_signal(&n->queue_cond);
  pthread_mutex_unlock(&n->queue_mutex);
}

void rt_native_lock(rt_native * n) {pthread_mutex_lock(&n->lock);}
void rt_native_unlock(rt_native * n) {pthread_mutex_unlock(&n->lock);}

/*
 * Wait up to timeout_ns for queued records; copy up to max_records of the oldest into out
 * (record_len doubles each). Returns how many.
 */
size_t rt_native_read(rt_native * n, double * out, size_t max_records, int64_t timeout_ns)
{
  pthread_mutex_lock(&n->queue_mutex);
  int64_t deadline = rt_now_ns() + timeout_ns;
  while (n->written == n->read) {
    int64_t left = deadline - rt_now_ns();
    if (left <= 0 || timed_wait(&n->queue_cond, &n->queue_mutex, left) == ETIMEDOUT) {
      break;
    }
  }
  size_t k = 0;
  while (k < max_records && n->read < n->written) {
    memcpy(out + k * n->record_len, n->ring + (n->read % n->slots) * n->record_len,
      n->record_len * sizeof(double));
    n->read++;
    k++;
  }
  pthread_mutex_unlock(&n->queue_mutex);
  return k;
}

/* Counters: 0 steps, 1 rejected, 2 publish errors, 3 records dropped (queue full). */
uint64_t rt_native_count(rt_native * n, int which)
{
  uint64_t v = 0;
  pthread_mutex_lock(&n->lock);
  if (which == 0) {v = n->steps;} else if (which == 1) {v = n->rejected;}
  else if (which == 2) {v = n->publish_errors;}
  pthread_mutex_unlock(&n->lock);
  if (which == 3) {
    pthread_mutex_lock(&n->queue_mutex);
    v = n->dropped;
    pthread_mutex_unlock(&n->queue_mutex);
  }
  return v;
}

/* The last publish error (valid after a publish error was counted). */
const char * rt_native_error(rt_native * n) {return n->error;}

/* Free it; the channel listening with it must be closed first. */
void rt_native_destroy(rt_native * n)
{
  if (n == NULL) {
    return;
  }
  pthread_mutex_destroy(&n->lock);
  pthread_mutex_destroy(&n->queue_mutex);
  pthread_cond_destroy(&n->queue_cond);
  free(n->ring);
  free(n);
}
