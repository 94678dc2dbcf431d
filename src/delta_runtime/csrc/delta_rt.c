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
 * Loaded with ctypes (no CPython API): see delta_runtime/rt.py.
 *
 * One file though over 800 lines: it is one shared library loaded by ctypes, and the
 * channel, the clock and the loop's C entry share its static state and its CDR offsets
 * (checked against delta_runtime.rt's field tables when the library is loaded).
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
/* What this file assumes of the loop messages' CDR layout. delta_runtime.rt builds the
 * layouts from one table of their fields and checks these against it when it loads this
 * library (rt_cdr_layout): change both together. */
#define CDR_HEADER 4 /* the encapsulation header before the body */
#define SEQ_AT 4 /* the uint64 seq of both loop messages, after the 4-byte CDR header */
#define ECHO_LEN 16 /* seq (u64), stamp sec (i32), nanosec (u32): the same in both */
#define COMMAND_LEN 56 /* a HardwareCommand */

/* The layout constants above, by number (0 SEQ_AT, 1 ECHO_LEN, 2 COMMAND_LEN,
 * 3 CDR_HEADER); -1 for another. */
long rt_cdr_layout(int which)
{
  switch (which) {
    case 0: return SEQ_AT;
    case 1: return ECHO_LEN;
    case 2: return COMMAND_LEN;
    case 3: return CDR_HEADER;
    default: return -1;
  }
}

/* A ring of (seq, CLOCK_MONOTONIC ns) pairs, drained by the owner; the oldest is dropped
 * when it is full. Its users hold their own mutex around every call. */
typedef struct rt_log
{
  uint64_t * seq;
  int64_t * ns;
  size_t slots;
  size_t head; /* next write */
  size_t tail; /* next read */
  uint64_t dropped;
} rt_log;

static int log_init(rt_log * log, size_t slots)
{
  log->slots = slots > 0 ? slots : 1;
  log->seq = calloc(log->slots, sizeof(uint64_t));
  log->ns = calloc(log->slots, sizeof(int64_t));
  return log->seq != NULL && log->ns != NULL;
}

static void log_free(rt_log * log)
{
  free(log->seq);
  free(log->ns);
}

static void log_push(rt_log * log, uint64_t seq, int64_t ns)
{
  size_t next = (log->head + 1) % log->slots;
  if (next == log->tail) {
    log->tail = (log->tail + 1) % log->slots;
    log->dropped++;
  }
  log->seq[log->head] = seq;
  log->ns[log->head] = ns;
  log->head = next;
}

static size_t log_drain(rt_log * log, uint64_t * seqs, int64_t * ns, size_t max)
{
  size_t n = 0;
  while (n < max && log->tail != log->head) {
    seqs[n] = log->seq[log->tail];
    ns[n] = log->ns[log->tail];
    log->tail = (log->tail + 1) % log->slots;
    n++;
  }
  return n;
}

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
  /* The newest seq an honest message may carry (the sample last published by a clock);
   * a message beyond it (2^64 - 1 from a forger) is counted in `ahead` and neither becomes
   * the newest nor wakes anyone: it could otherwise stand in for the real answer that a
   * tick latches or a lockstep waits for. UINT64_MAX: no limit (set by the clock). */
  uint64_t seq_limit;
  uint64_t ahead;
  uint64_t count;
  uint64_t oversize;
  rt_log log; /* arrivals (seq, ns) */
  /* lockstep relay: a clock told of each message taken (see rt_clock), under relay_lock */
  pthread_mutex_t relay_lock;
  void (*relay)(void * clock);
  void * relay_clock;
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
  ch->seq_limit = UINT64_MAX;
  int logged = log_init(&ch->log, log_slots);
  pthread_mutex_init(&ch->mutex, NULL);
  pthread_cond_init(&ch->cond, NULL);
  pthread_mutex_init(&ch->relay_lock, NULL);
  if (ch->latest == NULL || !logged) {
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

/* Keep the message just taken (ch->msg) as the newest, log its arrival, wake waiters;
 * 0 if it was dropped for a seq beyond the limit, else 1. */
static int stash(rt_channel * ch, int64_t now)
{
  size_t len = ch->msg.buffer_length;
  uint64_t seq = read_seq(ch, ch->msg.buffer, len);
  pthread_mutex_lock(&ch->mutex);
  if (seq > ch->seq_limit) {
    ch->ahead++;
    pthread_mutex_unlock(&ch->mutex);
    return 0;
  }
  if (len <= ch->capacity) {
    memcpy(ch->latest, ch->msg.buffer, len);
    ch->latest_len = len;
    ch->latest_arrival_ns = now;
    ch->latest_seq = seq;
    ch->count++;
  } else {
    ch->oversize++;
  }
  log_push(&ch->log, seq, now);
  pthread_mutex_unlock(&ch->mutex);
  pthread_cond_broadcast(&ch->cond); /* after the unlock: a woken waiter does not block */
  pthread_mutex_lock(&ch->relay_lock);
  if (ch->relay != NULL) {
    ch->relay(ch->relay_clock);
  }
  pthread_mutex_unlock(&ch->relay_lock);
  return 1;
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
    if (stash(ch, now) && ch->handler != NULL && ch->msg.buffer_length <= ch->capacity) {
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

/* One of the channel's counters, read under its lock. */
static uint64_t locked_count(rt_channel * ch, const uint64_t * counter)
{
  pthread_mutex_lock(&ch->mutex);
  uint64_t n = *counter;
  pthread_mutex_unlock(&ch->mutex);
  return n;
}

/* rcl errors seen by the listener since the start (the message was dropped). */
uint64_t rt_channel_listen_errors(rt_channel * ch)
{
  return locked_count(ch, &ch->listen_errors);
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
  pthread_mutex_lock(&ch->mutex);
  size_t n = log_drain(&ch->log, seqs, arrivals, max);
  pthread_mutex_unlock(&ch->mutex);
  return n;
}

uint64_t rt_channel_log_dropped(rt_channel * ch)
{
  return locked_count(ch, &ch->log.dropped);
}

/* Set the newest seq a message may carry to become the newest (see seq_limit). */
void rt_channel_set_seq_limit(rt_channel * ch, uint64_t limit)
{
  pthread_mutex_lock(&ch->mutex);
  ch->seq_limit = limit;
  pthread_mutex_unlock(&ch->mutex);
}

/* Messages dropped for a seq beyond the limit. */
uint64_t rt_channel_ahead(rt_channel * ch)
{
  return locked_count(ch, &ch->ahead);
}

/* Wait until the newest message has seq == want (1), or timeout / thread end (0). A later
 * seq echoes no sample published yet (a forged or broken command): it never counts, so
 * that no seq, 2^64 - 1 included, can make a lockstep clock run ahead. */
int rt_channel_wait_seq(rt_channel * ch, uint64_t want, int64_t timeout_ns)
{
  int64_t deadline_ns = rt_now_ns() + timeout_ns;
  pthread_mutex_lock(&ch->mutex);
  int ok = 0;
  for (;;) {
    if (ch->count > 0 && ch->latest_seq == want) {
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
  pthread_mutex_destroy(&ch->relay_lock);
  free(ch->latest);
  log_free(&ch->log);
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
  uint8_t out[COMMAND_LEN] = {0x00, 0x01, 0x00, 0x00};
  if (len < SEQ_AT + ECHO_LEN) {
    return;
  }
  memcpy(out + SEQ_AT, buf + SEQ_AT, ECHO_LEN); /* seq (u64), stamp sec (i32), nanosec */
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

/*
 * The loop's clock in C (delta_hw/sim_hardware.py clock:=c; delta_bringup.pingpong
 * --path c_clock): a thread that publishes a pre-packed sample at each tick and, just
 * before, snapshots the newest message of a channel (the command), as the servo board's
 * interrupt latches the newest command at its tick. Its owner (a Python thread) waits for
 * each tick (rt_clock_wait_tick: the snapshot, the tick's count), computes the next sample
 * and hands it over (rt_clock_submit) before the next deadline; the clock never publishes a
 * sample twice and never one it has not been given.
 *
 *   - realtime: ticks on absolute CLOCK_MONOTONIC deadlines (clock_nanosleep, so the mean
 *     rate does not drift). A sample handed over after its deadline goes out at once; a tick
 *     more than one period late is an overrun, and when it is later than max_lag the
 *     deadlines move to now (a slip) instead of ticking back to back. The owner is woken
 *     after the publish. (Measured, sim_hardware answered by a C echo, three alternating
 *     10 s runs: this thread 98.9-99.1 % on time, p50 208-227 us; the owner's own thread
 *     running the tick inside the wait, one wake-up less per tick, 97.8-98.1 %, p50
 *     260-278 us, with fewer overruns, 66-71 against 94-143; that thread also holding the
 *     owner back until the answer came, 98.0-98.4 %.)
 *   - lockstep: tick k goes out as soon as sample k has been handed over and the command
 *     echoing sample k-1 has arrived on the channel (or wait_ns has passed: a miss, which
 *     the board counts itself), from whichever thread completes that pair: the channel's
 *     (the middleware's receive thread, as the command is taken) or the owner's (in
 *     rt_clock_submit). No thread is woken on that path; the clock's own thread only
 *     ticks a sample that has waited wait_ns.
 *   - auto_seq: no owner: the clock writes its tick count as the sample's seq (at the
 *     channel's seq offset) and the sample is always ready (the transport floor).
 *
 * Each tick's (seq, publish time) goes to a log drained by the owner (loop timing).
 */
typedef struct rt_clock
{
  rcl_publisher_t * publisher;
  rt_channel * channel; /* the commands (may be NULL: no snapshot, no lockstep wait) */
  int lockstep;
  int auto_seq;
  int64_t period_ns;
  int64_t max_lag_ns;
  int64_t wait_ns;
  int fifo_priority;
  pthread_t thread;
  int started;
  volatile int stop;
  int running;
  pthread_mutex_t mutex;
  pthread_cond_t cond;
  /* the sample to publish next */
  uint8_t * sample;
  uint8_t * out; /* the sample being published (the owner may fill `sample` meanwhile) */
  size_t sample_len;
  size_t capacity;
  int ready;
  /* the last tick */
  uint64_t ticks;
  uint64_t tick_seq;
  int64_t tick_ns;
  int64_t tick_late_ns;
  uint8_t * command; /* the channel's newest message at that tick */
  size_t command_len;
  uint64_t command_count;
  /* counters */
  uint64_t overruns;
  uint64_t slips;
  uint64_t lockstep_timeouts;
  uint64_t publish_errors;
  int64_t worst_late_ns;
  uint64_t waited_for_owner;
  uint64_t woke_late;
  int64_t ready_ns; /* when the pending sample was handed over */
  int64_t deadline; /* realtime: the next tick's */
  pthread_mutex_t publish_lock; /* one publish at a time, in tick order */
  rt_log log; /* ticks (seq, publish ns) */
  char error[RT_ERR_LEN];         /* read under the mutex */
  char publish_error[RT_ERR_LEN]; /* the clock thread's own */
} rt_clock;

void rt_clock_destroy(rt_clock * c);

/* NULL when an argument is out of range or memory is short. */
rt_clock * rt_clock_create(
  void * publisher, rt_channel * channel, size_t capacity, int lockstep, int auto_seq,
  int64_t period_ns, int64_t max_lag_ns, int64_t wait_ns, size_t log_slots)
{
  if (publisher == NULL || capacity < 12 || capacity > 65536 || period_ns <= 0 ||
    max_lag_ns < 0 || wait_ns <= 0 || log_slots < 1 || (lockstep && channel == NULL))
  {
    return NULL;
  }
  rt_clock * c = calloc(1, sizeof(rt_clock));
  if (c == NULL) {
    return NULL;
  }
  c->publisher = (rcl_publisher_t *)publisher;
  c->channel = channel;
  c->lockstep = lockstep;
  c->auto_seq = auto_seq;
  c->period_ns = period_ns;
  c->max_lag_ns = max_lag_ns;
  c->wait_ns = wait_ns;
  c->capacity = capacity;
  c->sample = calloc(capacity, 1);
  c->out = calloc(capacity, 1);
  c->command = calloc(capacity, 1);
  int logged = log_init(&c->log, log_slots);
  pthread_mutex_init(&c->mutex, NULL);
  pthread_cond_init(&c->cond, NULL);
  pthread_mutex_init(&c->publish_lock, NULL);
  if (c->sample == NULL || c->out == NULL || c->command == NULL || !logged) {
    rt_clock_destroy(c);
    return NULL;
  }
  return c;
}

static uint64_t sample_seq(const rt_clock * c)
{
  uint64_t seq = 0;
  memcpy(&seq, c->sample + SEQ_AT, sizeof(seq));
  return seq;
}

/* Wait (mutex held) until the sample is ready or a stop; 1 ready, 0 stopped. */
static int clock_wait_ready(rt_clock * c)
{
  while (!c->ready) {
    if (c->stop) {
      return 0;
    }
    timed_wait(&c->cond, &c->mutex, RT_WAIT_SLICE_NS);
  }
  return !c->stop;
}

static void clock_sleep_until(int64_t deadline_ns)
{
  struct timespec ts = {.tv_sec = deadline_ns / 1000000000LL,
    .tv_nsec = deadline_ns % 1000000000LL};
  while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL) == EINTR) {
  }
}

/* Lockstep (mutex held): sample ready, and the first or answered (the command echoing the
 * last tick has arrived)? Only an exact echo answers: a seq beyond the last tick (2^64 - 1
 * from a forger) would otherwise tick the clock ahead of its controller. */
static int lockstep_due(rt_clock * c)
{
  if (!c->ready || c->stop) {
    return 0;
  }
  if (c->ticks == 0) {
    return 1;
  }
  rt_channel * ch = c->channel;
  pthread_mutex_lock(&ch->mutex);
  int answered = ch->count > 0 && ch->latest_seq == c->tick_seq;
  pthread_mutex_unlock(&ch->mutex);
  return answered;
}

static void clock_tick(rt_clock * c, int64_t late_ns);

/* The channel's relay: a command was taken; tick if that completes the pair. */
static void lockstep_relay(void * arg)
{
  rt_clock * c = (rt_clock *)arg;
  pthread_mutex_lock(&c->mutex);
  if (lockstep_due(c)) {
    clock_tick(c, 0);
  }
  pthread_mutex_unlock(&c->mutex);
}

/*
 * Publish the ready sample (mutex held on entry and on return). In lockstep the owner is
 * woken before the publish call (tens of microseconds in the middleware): it steps the next
 * interval meanwhile (the speed is what counts there), into the buffer this tick has copied
 * out. In realtime it is woken after it, so that its step does not compete for the CPUs
 * with the sample's delivery and answer (the latency is what counts there; the period
 * leaves it time enough).
 */
static void clock_tick(rt_clock * c, int64_t late_ns)
{
  uint64_t seq = sample_seq(c);
  if (c->channel != NULL) {
    rt_channel * ch = c->channel;
    pthread_mutex_lock(&ch->mutex);
    size_t len = ch->latest_len <= c->capacity ? ch->latest_len : 0;
    memcpy(c->command, ch->latest, len);
    c->command_len = len;
    c->command_count = ch->count;
    ch->seq_limit = seq; /* from now on an answer may echo this sample, none beyond */
    pthread_mutex_unlock(&ch->mutex);
  }
  size_t len = c->sample_len;
  int64_t now = rt_now_ns();
  c->ticks++;
  c->tick_seq = seq;
  c->tick_ns = now;
  c->tick_late_ns = late_ns;
  log_push(&c->log, seq, now);
  pthread_mutex_lock(&c->publish_lock); /* taken in tick order, before the mutex is let go */
  memcpy(c->out, c->sample, len);     /* `out` is the publish lock's; `sample` the owner's */
  if (c->auto_seq) {
    uint64_t following = seq + 1;
    memcpy(c->sample + SEQ_AT, &following, sizeof(following));
  } else {
    c->ready = 0;
  }
  pthread_mutex_unlock(&c->mutex);
  if (c->lockstep) { /* after the unlock: the woken owner does not block on the mutex */
    pthread_cond_broadcast(&c->cond);
  }
  int failed = rt_publish(c->publisher, c->out, len, c->publish_error, RT_ERR_LEN) != 0;
  pthread_mutex_unlock(&c->publish_lock);
  pthread_mutex_lock(&c->mutex);
  if (!c->lockstep) {
    pthread_cond_broadcast(&c->cond);
  }
  if (failed) {
    c->publish_errors++;
    memcpy(c->error, c->publish_error, RT_ERR_LEN);
  }
}

/*
 * Realtime (mutex held on entry and on return): sleep to the deadline, wait for the
 * sample if it has not been handed over, tick, move the deadline. 0 on a stop.
 */
static int realtime_tick(rt_clock * c)
{
  int64_t deadline = c->deadline;
  pthread_mutex_unlock(&c->mutex);
  if (deadline > rt_now_ns()) {
    clock_sleep_until(deadline);
  }
  pthread_mutex_lock(&c->mutex);
  int64_t woke = rt_now_ns();
  if (!c->ready) {
    c->waited_for_owner++; /* the owner had not handed the sample over by the deadline */
  }
  if (woke - deadline > c->period_ns) {
    c->woke_late++; /* the clock's thread itself woke a period late (the timer or the CPU) */
  }
  if (!clock_wait_ready(c)) {
    return 0;
  }
  int64_t now = rt_now_ns();
  int64_t late = now - deadline;
  if (late > c->period_ns) {
    c->overruns++;
    if (late > c->worst_late_ns) {
      c->worst_late_ns = late;
    }
    if (late > c->max_lag_ns) {
      c->slips++;
      deadline = now;
    }
  }
  clock_tick(c, late > 0 ? late : 0);
  c->deadline = deadline + c->period_ns;
  return 1;
}

static void * clock_thread(void * arg)
{
  rt_clock * c = (rt_clock *)arg;
  sigset_t set; /* signals are the main thread's (its executor shuts down cleanly) */
  sigemptyset(&set);
  sigaddset(&set, SIGINT);
  sigaddset(&set, SIGTERM);
  pthread_sigmask(SIG_BLOCK, &set, NULL);
  if (c->fifo_priority > 0) {
    struct sched_param sp = {.sched_priority = c->fifo_priority};
    int rc = pthread_setschedparam(pthread_self(), SCHED_FIFO, &sp);
    if (rc != 0) {
      c->fifo_priority = -rc;
    }
  }
  pthread_mutex_lock(&c->mutex);
  while (!c->stop) {
    if (c->lockstep) {
      /* The watchdog: a sample that has waited wait_ns for its pair goes out (a miss). */
      int64_t now = rt_now_ns();
      int64_t next = now + RT_WAIT_SLICE_NS;
      if (c->ready) {
        if (now - c->ready_ns >= c->wait_ns) {
          if (!lockstep_due(c)) {
            c->lockstep_timeouts++;
          }
          clock_tick(c, 0);
          continue;
        }
        if (c->ready_ns + c->wait_ns < next) {
          next = c->ready_ns + c->wait_ns;
        }
      }
      pthread_mutex_unlock(&c->mutex);
      clock_sleep_until(next);
      pthread_mutex_lock(&c->mutex);
      continue;
    }
    if (!realtime_tick(c)) {
      break;
    }
  }
  c->running = 0;
  pthread_cond_broadcast(&c->cond);
  pthread_mutex_unlock(&c->mutex);
  return NULL;
}

/* Hand over the next sample (len <= capacity): 0; -1 if the last one has not gone out. */
int rt_clock_submit(rt_clock * c, const uint8_t * buf, size_t len)
{
  if (len > c->capacity || len < SEQ_AT + 8) {
    return -2;
  }
  pthread_mutex_lock(&c->mutex);
  int rc = -1;
  if (!c->ready) {
    memcpy(c->sample, buf, len);
    c->sample_len = len;
    c->ready = 1;
    c->ready_ns = rt_now_ns();
    rc = 0;
    if (c->lockstep && c->started && lockstep_due(c)) {
      clock_tick(c, 0); /* answered already: out from this thread, nobody woken */
    }
  }
  pthread_mutex_unlock(&c->mutex);
  if (rc == 0 && !c->lockstep) { /* after the unlock: the woken clock does not block */
    pthread_cond_broadcast(&c->cond);
  }
  return rc;
}

/* Start the thread (fifo_priority > 0: SCHED_FIFO). 0, or -1 with the error set. */
int rt_clock_start(rt_clock * c, int fifo_priority)
{
  if (c->started) {
    pthread_mutex_lock(&c->mutex);
    snprintf(c->error, RT_ERR_LEN, "clock already started");
    pthread_mutex_unlock(&c->mutex);
    return -1;
  }
  c->stop = 0;
  c->running = 1;
  c->deadline = rt_now_ns();
  c->fifo_priority = fifo_priority;
  int rc = pthread_create(&c->thread, NULL, clock_thread, c);
  if (rc != 0) {
    c->running = 0;
    pthread_mutex_lock(&c->mutex);
    snprintf(c->error, RT_ERR_LEN, "pthread_create: %s", strerror(rc));
    pthread_mutex_unlock(&c->mutex);
    return -1;
  }
  pthread_mutex_lock(&c->mutex);
  c->started = 1;
  pthread_mutex_unlock(&c->mutex);
  if (c->lockstep) {
    pthread_mutex_lock(&c->channel->relay_lock);
    c->channel->relay = lockstep_relay;
    c->channel->relay_clock = c;
    pthread_mutex_unlock(&c->channel->relay_lock);
    lockstep_relay(c); /* a sample handed over before the start goes out now */
  }
  return 0;
}

/*
 * Wait up to timeout_ns for a tick after the first `seen` ticks. Returns the tick count
 * (> seen) and copies the command snapshot of the newest tick (its length in *command_len,
 * the channel's message count then in *command_count) and the tick's seq, publish time
 * and lateness; 0 on timeout or when the clock has stopped.
 */
uint64_t rt_clock_wait_tick(
  rt_clock * c, uint64_t seen, int64_t timeout_ns, uint8_t * command, size_t cap,
  size_t * command_len, uint64_t * command_count, int64_t * tick)
{
  int64_t deadline = rt_now_ns() + timeout_ns;
  uint64_t got = 0;
  pthread_mutex_lock(&c->mutex);
  for (;;) {
    if (c->ticks > seen) {
      size_t len = c->command_len <= cap ? c->command_len : 0;
      memcpy(command, c->command, len);
      *command_len = len;
      *command_count = c->command_count;
      tick[0] = (int64_t)c->tick_seq;
      tick[1] = c->tick_ns;
      tick[2] = c->tick_late_ns;
      got = c->ticks;
      break;
    }
    if (!c->running) {
      break;
    }
    int64_t left = deadline - rt_now_ns();
    if (left <= 0) {
      break;
    }
    timed_wait(&c->cond, &c->mutex, left);
  }
  pthread_mutex_unlock(&c->mutex);
  return got;
}

/* Move up to max logged (seq, publish ns) pairs out; returns how many. */
size_t rt_clock_drain(rt_clock * c, uint64_t * seqs, int64_t * times, size_t max)
{
  pthread_mutex_lock(&c->mutex);
  size_t n = log_drain(&c->log, seqs, times, max);
  pthread_mutex_unlock(&c->mutex);
  return n;
}

/*
 * Counters: 0 ticks, 1 overruns, 2 slips, 3 lockstep timeouts, 4 publish errors,
 * 5 log entries dropped, 6 worst lateness ns, 7 running, 8 scheduling (priority, 0, -errno),
 * 9 realtime ticks whose sample was not handed over by the deadline, 10 realtime ticks whose
 * thread woke more than a period after the deadline.
 */
int64_t rt_clock_count(rt_clock * c, int which)
{
  pthread_mutex_lock(&c->mutex);
  int64_t v = 0;
  switch (which) {
    case 0: v = (int64_t)c->ticks; break;
    case 1: v = (int64_t)c->overruns; break;
    case 2: v = (int64_t)c->slips; break;
    case 3: v = (int64_t)c->lockstep_timeouts; break;
    case 4: v = (int64_t)c->publish_errors; break;
    case 5: v = (int64_t)c->log.dropped; break;
    case 6: v = c->worst_late_ns; break;
    case 7: v = c->running; break;
    case 8: v = c->fifo_priority; break;
    case 9: v = (int64_t)c->waited_for_owner; break;
    case 10: v = (int64_t)c->woke_late; break;
    default: v = -1;
  }
  pthread_mutex_unlock(&c->mutex);
  return v;
}

/* The last error's text (copied into buf). */
void rt_clock_error(rt_clock * c, char * buf, size_t cap)
{
  pthread_mutex_lock(&c->mutex);
  snprintf(buf, cap, "%s", c->error);
  pthread_mutex_unlock(&c->mutex);
}

/* Stop the thread (within 20 ms, or after a lockstep wait slice) and wake waiters. */
void rt_clock_stop(rt_clock * c)
{
  if (c->lockstep) { /* no relay runs after this */
    pthread_mutex_lock(&c->channel->relay_lock);
    c->channel->relay = NULL;
    c->channel->relay_clock = NULL;
    pthread_mutex_unlock(&c->channel->relay_lock);
  }
  pthread_mutex_lock(&c->mutex);
  c->stop = 1;
  pthread_cond_broadcast(&c->cond);
  pthread_mutex_unlock(&c->mutex);
  if (c->started) {
    pthread_join(c->thread, NULL);
  }
  c->started = 0;
  pthread_mutex_lock(&c->mutex);
  c->running = 0;
  pthread_cond_broadcast(&c->cond);
  pthread_mutex_unlock(&c->mutex);
}

/* Stop and free; the channel and publisher it uses must outlive this call. */
void rt_clock_destroy(rt_clock * c)
{
  if (c == NULL) {
    return;
  }
  rt_clock_stop(c);
  pthread_mutex_destroy(&c->mutex);
  pthread_cond_destroy(&c->cond);
  pthread_mutex_destroy(&c->publish_lock);
  free(c->sample);
  free(c->out);
  free(c->command);
  log_free(&c->log);
  free(c);
}

/*
 * The machine's own stalls, below any software of ours (delta_bringup.bench_loop): read
 * CLOCK_MONOTONIC in a busy loop on the calling thread for `seconds` and count the gaps
 * between two reads longer than each of thresholds_ns[0..n) (a gap is time this thread
 * could not run: the hypervisor took the vCPU, an interrupt, another thread of the same
 * or higher priority). worst_ns gets the longest gap, stalled_ns the sum of the gaps
 * longer than thresholds_ns[0]. The caller pins the thread to a CPU.
 */
void rt_stall_probe(
  double seconds, const int64_t * thresholds_ns, size_t n, uint64_t * counts,
  int64_t * worst_ns, int64_t * stalled_ns)
{
  int64_t t0 = rt_now_ns();
  int64_t end = t0 + (int64_t)(seconds * 1e9);
  int64_t last = t0;
  *worst_ns = 0;
  *stalled_ns = 0;
  for (size_t i = 0; i < n; i++) {
    counts[i] = 0;
  }
  for (;;) {
    int64_t t = rt_now_ns();
    int64_t gap = t - last;
    last = t;
    if (n > 0 && gap > thresholds_ns[0]) {
      *stalled_ns += gap;
      if (gap > *worst_ns) {
        *worst_ns = gap;
      }
      for (size_t i = 0; i < n; i++) {
        if (gap > thresholds_ns[i]) {
          counts[i]++;
        }
      }
    }
    if (t >= end) {
      break;
    }
  }
}
