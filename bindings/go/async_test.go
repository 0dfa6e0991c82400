package blacklion

import (
	"errors"
	"strings"
	"testing"
	"time"

	examplesv1 "blacklion.dev/go/pb/blacklion/examples/v1"
)

// script is an AsyncRouter whose Main is a test's function.
type script struct {
	AsyncBase
	main func(a *AsyncBase) error
}

func (s *script) Main() error { return s.main(&s.AsyncBase) }

// start runs Main as Delegate.Run does (on its own goroutine here; the test is the Delegate);
// the channel closes when Main has returned.
func start(s *script) chan struct{} {
	s.setAppRunning(true)
	s.afterInitialize(Context{Name: "t", StartTimeNs: 0})
	done := make(chan struct{})
	go func() {
		runMain(s, "t")
		s.setAppRunning(false)
		close(done)
	}()
	return done
}

const dt = 10_000_000 // 10 ms

func TestLockStepTheApplicationSendsAtTheSameTickEveryTime(t *testing.T) {
	for run := 0; run < 20; run++ {
		s := &script{main: func(a *AsyncBase) error {
			for i, at := range []int64{30 * dt, 70 * dt} {
				if !a.WaitUntil(at, time.Minute) {
					return errors.New("run ended early")
				}
				time.Sleep(time.Millisecond) // a slow application: the step must wait for it
				a.Send("ground.cmd", &examplesv1.MassState{PositionM: float64(i)})
			}
			a.WaitUntil(1<<62, time.Minute)
			return nil
		}}
		done := start(s)
		var sentAt []int
		for k := 0; k < 100; k++ {
			out, err := s.RouteOut(int64(k) * dt)
			if err != nil {
				t.Fatal(err)
			}
			if len(out) > 0 {
				if len(out) != 1 || out[0].Name != "ground.cmd" {
					t.Fatalf("tick %d: %v", k, out)
				}
				sentAt = append(sentAt, k)
			}
			if err := s.Step(int64(k)*dt, dt); err != nil {
				t.Fatal(err)
			}
		}
		// sent after the steps that reached 0.3 s and 0.7 s: published at ticks 30 and 70
		if len(sentAt) != 2 || sentAt[0] != 30 || sentAt[1] != 70 {
			t.Fatalf("run %d: published at ticks %v, want [30 70]", run, sentAt)
		}
		s.Finish("completed")
		<-done
	}
}

func TestWaitUntilIsFalseWhenTheRunFinishesFirst(t *testing.T) {
	got := make(chan bool, 1)
	s := &script{main: func(a *AsyncBase) error {
		got <- a.WaitUntil(1<<62, time.Minute)
		return nil
	}}
	done := start(s)
	if err := s.Step(0, dt); err != nil { // waits until Main is blocked in WaitUntil
		t.Fatal(err)
	}
	if r, ok := s.Finished(); ok {
		t.Fatalf("finished before Finish: %q", r)
	}
	s.Finish("completed")
	if <-got {
		t.Fatal("WaitUntil true after Finish")
	}
	<-done
	if r, ok := s.Finished(); !ok || r != "completed" {
		t.Fatalf("Finished() = %q, %v", r, ok)
	}
	if s.SimTimeNs() != dt {
		t.Fatalf("sim time %d", s.SimTimeNs())
	}
}

func TestWaitUntilTimesOutFalseAndReachedTrue(t *testing.T) {
	a := &AsyncBase{}
	t0 := time.Now()
	if a.WaitUntil(5, 30*time.Millisecond) {
		t.Fatal("WaitUntil true before sim time reached it")
	}
	if time.Since(t0) < 30*time.Millisecond {
		t.Fatal("returned before its timeout")
	}
	a.afterInitialize(Context{StartTimeNs: 5})
	if !a.WaitUntil(5, 0) { // reached already: no wait
		t.Fatal("WaitUntil false at the reached time")
	}
}

func TestInboxGetsWhatRouteInReceivedInOrder(t *testing.T) {
	a := &AsyncBase{}
	if _, ok := a.PollInbox(); ok || !a.InboxEmpty() {
		t.Fatal("a new inbox is not empty")
	}
	for i := uint64(0); i < 3; i++ {
		if err := a.RouteIn(Message{Name: "m1.state", Tick: i}); err != nil {
			t.Fatal(err)
		}
	}
	for i := uint64(0); i < 3; i++ {
		if m, ok := a.PollInbox(); !ok || m.Tick != i {
			t.Fatalf("message %d: %v %v", i, m, ok)
		}
	}
	if !a.InboxEmpty() {
		t.Fatal("inbox not empty after three polls")
	}
}

func TestAnApplicationErrorOrPanicFailsTheNextStepAndRouteOut(t *testing.T) {
	for _, how := range []string{"error", "panic"} {
		s := &script{main: func(a *AsyncBase) error {
			a.WaitUntil(3*dt, time.Minute)
			if how == "panic" {
				panic("ground script bug")
			}
			return errors.New("ground script bug")
		}}
		done := start(s)
		var failed error
		k := 0
		for ; k < 10 && failed == nil; k++ {
			if _, err := s.RouteOut(int64(k) * dt); err != nil {
				t.Fatalf("%s: RouteOut of tick %d failed before the application did: %v", how, k, err)
			}
			failed = s.Step(int64(k)*dt, dt)
		}
		// lock-step: the step that woke the application waits for it to end, and fails
		if k != 3 || failed == nil || !strings.Contains(failed.Error(), "the application failed: ") ||
			!strings.Contains(failed.Error(), "ground script bug") {
			t.Fatalf("%s: step %d: %v", how, k, failed)
		}
		if how == "panic" && !strings.Contains(failed.Error(), "panic: ground script bug") {
			t.Fatalf("the panic is not named: %v", failed)
		}
		if _, err := s.RouteOut(int64(k) * dt); err == nil || err.Error() != failed.Error() {
			t.Fatalf("%s: RouteOut after the failure: %v", how, err)
		}
		<-done
	}
}

func TestAStepTocksAnywayAfterIdleWait(t *testing.T) {
	release := make(chan struct{})
	s := &script{main: func(a *AsyncBase) error {
		<-release // busy outside WaitUntil: never idle
		return nil
	}}
	s.IdleWait = 50 * time.Millisecond
	done := start(s)
	t0 := time.Now()
	if err := s.Step(0, dt); err != nil {
		t.Fatal(err)
	}
	if w := time.Since(t0); w < 50*time.Millisecond || w > 5*time.Second {
		t.Fatalf("the step waited %v, IdleWait is 50 ms", w)
	}
	s.NoLockstep = true
	t0 = time.Now()
	if err := s.Step(dt, dt); err != nil || time.Since(t0) > 40*time.Millisecond {
		t.Fatalf("NoLockstep: %v after %v", err, time.Since(t0))
	}
	close(release)
	<-done
	if err := s.Step(2*dt, dt); err != nil { // Main has returned: idle, no wait
		t.Fatal(err)
	}
}

type syncRouter struct{ Base }

func TestTheKindComesFromTheRouterUnlessGiven(t *testing.T) {
	for _, c := range []struct {
		router Router
		kind   Kind
		want   Kind
		err    string
	}{
		{&syncRouter{}, 0, Sync, ""},
		{&syncRouter{}, Listener, Listener, ""},
		{&syncRouter{}, Async, 0, "an async node needs an AsyncRouter"},
		{&script{}, 0, Async, ""},
		{&script{}, Sync, 0, "an AsyncRouter runs as an async node, not as a sync node"},
	} {
		d, err := NewDelegate(c.router, "n", "tcp://127.0.0.1:1", Options{Kind: c.kind})
		if c.err != "" {
			if err == nil || !strings.Contains(err.Error(), c.err) {
				t.Fatalf("%T %v: %v, want %q", c.router, c.kind, err, c.err)
			}
			continue
		}
		if err != nil || d.opt.Kind != c.want || d.core.Kind != c.want {
			t.Fatalf("%T %v: %v %v", c.router, c.kind, d, err)
		}
	}
}

func TestMainDoesNotRunWhenTheDelegateEndsBeforeInitialize(t *testing.T) {
	ran := false
	s := &script{main: func(*AsyncBase) error { ran = true; return nil }}
	d, err := NewDelegate(s, "n", "tcp://127.0.0.1:1", Options{ConnectTimeout: 200 * time.Millisecond})
	if err != nil {
		t.Fatal(err)
	}
	if code := d.Run(); code != ExitControllerLost {
		t.Fatalf("exit code %d, want %d", code, ExitControllerLost)
	}
	if ran {
		t.Fatal("Main ran without Initialize")
	}
	if r, ok := s.Finished(); !ok || !strings.HasPrefix(r, "aborted: ") {
		t.Fatalf("Finished() = %q, %v", r, ok)
	}
}
