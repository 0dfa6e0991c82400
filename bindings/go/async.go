package blacklion

import (
	"fmt"
	"os"
	"runtime/debug"
	"sync"
	"time"

	"google.golang.org/protobuf/proto"
)

// DefaultIdleWait is how long a step of an async node waits for its application to go idle
// before it Tocks anyway (AsyncBase.IdleWait 0).
const DefaultIdleWait = 5 * time.Second

// AsyncRouter is the Router of an async (event-driven) node, e.g. a ground system: embed AsyncBase
// and define Main. Run (RunNode) calls Main on the calling goroutine once Initialize has
// returned, and runs the Delegate on a goroutine of its own; the two exchange through AsyncBase's
// mutex-guarded outbox and inbox. Main returning an error, or panicking, is the node's failure:
// the Delegate's next RouteOut or Step fails with "the application failed: ...", the node sends
// Error{NODE_FAILURE} naming it and exits 1.
type AsyncRouter interface {
	Router
	// Main is the application. It calls Send whenever it likes (published at the next tick),
	// reads PollInbox and blocks in WaitUntil to act at a sim time.
	Main() error
	async() *AsyncBase
}

// AsyncBase is embedded by an AsyncRouter (it embeds Base: Provide, Want, Expose). Its RouteOut,
// RouteIn, Step and Finish are the Delegate's side of the hand-over; a Router that defines its
// own must call these (r.AsyncBase.Step(...) etc.).
//
// Lock-step (the default): after each step the Delegate waits until the application is idle —
// blocked in WaitUntil for a later time, or returned from Main — before it Tocks, so a scripted
// application sends at the same tick on every run. In lock-step mode block only in WaitUntil.
// Set NoLockstep for applications driven by a person or the wall clock.
type AsyncBase struct {
	Base
	NoLockstep bool          // Tock without waiting for the application
	IdleWait   time.Duration // how long a step waits for the application (0: DefaultIdleWait)

	mu         sync.Mutex
	changed    chan struct{} // closed (and replaced) whenever the state below changes
	name       string
	outbox     []Publication
	inbox      []Message
	simTimeNs  int64
	finished   *string
	appRunning bool
	appErr     *string
	waitingFor *int64
}

func (a *AsyncBase) async() *AsyncBase { return a }

// NodeKind is Async: an AsyncRouter registers as an async node unless told otherwise.
func (a *AsyncBase) NodeKind() Kind { return Async }

// notify wakes every waiter; a.mu is held.
func (a *AsyncBase) notify() {
	if a.changed != nil {
		close(a.changed)
	}
	a.changed = make(chan struct{})
}

// await waits (a.mu held, released while waiting) until cond() or the timeout (<= 0: none);
// returns cond().
func (a *AsyncBase) await(cond func() bool, timeout time.Duration) bool {
	var expired <-chan time.Time
	if timeout > 0 {
		t := time.NewTimer(timeout)
		defer t.Stop()
		expired = t.C
	}
	for !cond() {
		if a.changed == nil {
			a.changed = make(chan struct{})
		}
		ch := a.changed
		a.mu.Unlock()
		select {
		case <-ch:
			a.mu.Lock()
		case <-expired:
			a.mu.Lock()
			return cond()
		}
	}
	return true
}

// Send queues `m` as `name`, serialized at once; published at the next tick. Safe from any
// goroutine.
func (a *AsyncBase) Send(name string, m proto.Message) { a.SendPublication(Publish(name, m)) }

// SendPublication queues a Publication made already (Publish); published at the next tick.
func (a *AsyncBase) SendPublication(p Publication) {
	a.mu.Lock()
	defer a.mu.Unlock()
	a.outbox = append(a.outbox, p)
}

// PollInbox returns the next received message, if any; it never blocks.
func (a *AsyncBase) PollInbox() (Message, bool) {
	a.mu.Lock()
	defer a.mu.Unlock()
	if len(a.inbox) == 0 {
		return Message{}, false
	}
	m := a.inbox[0]
	a.inbox = a.inbox[1:]
	return m, true
}

// InboxEmpty is true when PollInbox has nothing.
func (a *AsyncBase) InboxEmpty() bool {
	a.mu.Lock()
	defer a.mu.Unlock()
	return len(a.inbox) == 0
}

// WaitUntil blocks until sim time reaches tNs: true; false if the run finished first or the
// timeout (<= 0: none) passed.
func (a *AsyncBase) WaitUntil(tNs int64, timeout time.Duration) bool {
	a.mu.Lock()
	defer a.mu.Unlock()
	a.waitingFor = &tNs
	a.notify()
	a.await(func() bool { return a.simTimeNs >= tNs || a.finished != nil }, timeout)
	a.waitingFor = nil
	a.notify()
	return a.simTimeNs >= tNs
}

// SimTimeNs is the sim time reached: the start time once Initialize has returned, then t + dt
// after each step.
func (a *AsyncBase) SimTimeNs() int64 {
	a.mu.Lock()
	defer a.mu.Unlock()
	return a.simTimeNs
}

// Finished is the finish reason ("completed", "aborted: ...") once the run has ended.
func (a *AsyncBase) Finished() (string, bool) {
	a.mu.Lock()
	defer a.mu.Unlock()
	if a.finished == nil {
		return "", false
	}
	return *a.finished, true
}

func (a *AsyncBase) appError() error {
	if a.appErr != nil {
		return fmt.Errorf("the application failed: %s", *a.appErr)
	}
	return nil
}

// RouteOut hands the Delegate what Send queued (the Delegate's goroutine).
func (a *AsyncBase) RouteOut(int64) ([]Publication, error) {
	a.mu.Lock()
	defer a.mu.Unlock()
	if err := a.appError(); err != nil {
		return nil, err
	}
	out := a.outbox
	a.outbox = nil
	return out, nil
}

// RouteIn puts a received message in the inbox (the Delegate's goroutine).
func (a *AsyncBase) RouteIn(m Message) error {
	a.mu.Lock()
	defer a.mu.Unlock()
	a.inbox = append(a.inbox, m)
	return nil
}

func (a *AsyncBase) idle() bool {
	return !a.appRunning || (a.waitingFor != nil && *a.waitingFor > a.simTimeNs)
}

// Step advances sim time to tNs + dtNs, wakes WaitUntil and (lock-step) waits until the
// application is idle again (the Delegate's goroutine).
func (a *AsyncBase) Step(tNs, dtNs int64) error {
	a.mu.Lock()
	defer a.mu.Unlock()
	a.simTimeNs = tNs + dtNs
	a.notify()
	if !a.NoLockstep {
		wait := a.IdleWait
		if wait <= 0 {
			wait = DefaultIdleWait
		}
		if !a.await(a.idle, wait) {
			fmt.Fprintf(os.Stderr, "[%s] WARNING: application not idle %d ms after t=%d ns; "+
				"tocking anyway (lock-step lost)\n", a.name, wait.Milliseconds(), a.simTimeNs)
		}
	}
	return a.appError()
}

// Finish records the reason and wakes WaitUntil (the Delegate's goroutine).
func (a *AsyncBase) Finish(reason string) {
	a.mu.Lock()
	defer a.mu.Unlock()
	if a.finished == nil {
		a.finished = &reason
	}
	a.notify()
}

// afterInitialize: sim time starts at the run's start (the Delegate, after Initialize).
func (a *AsyncBase) afterInitialize(ctx Context) {
	a.mu.Lock()
	defer a.mu.Unlock()
	a.name, a.simTimeNs = ctx.Name, ctx.StartTimeNs
	a.notify()
}

func (a *AsyncBase) setAppRunning(on bool) {
	a.mu.Lock()
	defer a.mu.Unlock()
	a.appRunning = on
	a.notify()
}

// runMain calls r.Main, recording its error or panic as the application's failure.
func runMain(r AsyncRouter, name string) {
	a := r.async()
	fail := func(text string) {
		a.mu.Lock()
		defer a.mu.Unlock()
		a.appErr = &text
		a.notify()
	}
	defer func() {
		if p := recover(); p != nil {
			fmt.Fprintf(os.Stderr, "[%s] ERROR: application Main panicked: %v\n%s", name, p, debug.Stack())
			fail(fmt.Sprintf("panic: %v", p))
		}
	}()
	if err := r.Main(); err != nil {
		fmt.Fprintf(os.Stderr, "[%s] ERROR: application Main failed: %v\n", name, err)
		fail(err.Error())
	}
}
