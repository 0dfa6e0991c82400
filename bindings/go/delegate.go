package blacklion

import (
	"context"
	"errors"
	"fmt"
	"os"
	"os/signal"
	"runtime"
	"strings"
	"sync"
	"syscall"
	"time"

	"github.com/go-zeromq/zmq4"
	"github.com/go-zeromq/zmq4/security/plain"
	"google.golang.org/protobuf/reflect/protoreflect"

	blv1 "blacklion.dev/go/pb/blacklion/v1"
)

// Exit codes of a node process, as the Python and C++ Delegates (docs/protocol.md).
const (
	ExitOK             = 0
	ExitNodeFailure    = 1   // the Router failed; Error{NODE_FAILURE} sent
	ExitProtocol       = 2   // refused, or we found a protocol error / data loss
	ExitAborted        = 3   // Error{RUN_ABORTED|TIMEOUT|CONFLICT} received
	ExitControllerLost = 4   // the controller was silent too long
	ExitTerminated     = 143 // SIGTERM
)

// ProbeInterval is how often the readiness hello is resent until its echo.
const ProbeInterval = 20 * time.Millisecond

// Options of a Delegate.
type Options struct {
	Kind           Kind          // 0: the Router's own (Kinded), else Sync
	ConnectTimeout time.Duration // wait this long for Welcome (default 30 s)
	Token          string        // Register.token and the PLAIN password of PUB and SUB
	Batched        bool          // ask for batched ticks (Run: unless BLACKLION_BATCHED=0)
}

// Delegate runs one node's part of a run: the control DEALER, then PUB and SUB.
type Delegate struct {
	router     Router
	name, addr string
	opt        Options
	core       *Core
	ctx        context.Context
	cancel     context.CancelFunc
	dealer     zmq4.Socket
	pub, sub   zmq4.Socket
	control    chan []byte
	data       chan [][]byte
	lost       chan error
	sigterm    chan os.Signal
	hbInterval time.Duration
	hbTimeout  time.Duration
	idle       time.Duration
	lastHeard  time.Time
	lastSent   time.Time
	ticks      uint64
	matched    map[string]string // name -> type
	// closed once Initialize has returned (async nodes: Main starts then)
	initialized chan struct{}
	initOnce    sync.Once
	Err         string // why the run ended badly ("" if it did not)
}

type routerFailure struct{ err error }

func (r routerFailure) Error() string { return r.err.Error() }

type controllerLost struct{ msg string }

func (c controllerLost) Error() string { return c.msg }

var errTerminated = errors.New("terminated by SIGTERM")

// NewDelegate makes a Delegate for `router` named `name` at the control endpoint `addr`.
func NewDelegate(router Router, name, addr string, opt Options) (*Delegate, error) {
	if k, ok := router.(Kinded); ok && opt.Kind == 0 {
		opt.Kind = k.NodeKind()
	}
	if opt.Kind == 0 {
		opt.Kind = Sync
	}
	_, isAsync := router.(AsyncRouter)
	if opt.Kind == Async && !isAsync {
		return nil, fmt.Errorf("an async node needs an AsyncRouter (embed blacklion.AsyncBase, define Main)")
	}
	if isAsync && opt.Kind != Async {
		return nil, fmt.Errorf("an AsyncRouter runs as an async node, not as a %s node", opt.Kind)
	}
	if opt.ConnectTimeout == 0 {
		opt.ConnectTimeout = 30 * time.Second
	}
	if !strings.HasPrefix(addr, "tcp://") && !strings.HasPrefix(addr, "ipc://") {
		return nil, fmt.Errorf("controller %q: the Go Delegate speaks tcp:// and ipc:// (not unix://)", addr)
	}
	core, err := NewCore(name, opt.Kind, opt.Batched)
	if err != nil {
		return nil, err
	}
	host, _ := os.Hostname()
	core.Language, core.Host, core.Pid = "go ("+runtime.Version()+")", host, uint32(os.Getpid())
	core.Heartbeats, core.Token = true, opt.Token
	return &Delegate{router: router, name: name, addr: addr, opt: opt, core: core,
		control: make(chan []byte, 64), data: make(chan [][]byte, 4096), lost: make(chan error, 2),
		sigterm: make(chan os.Signal, 1), idle: 30 * time.Second}, nil
}

func (d *Delegate) log(level, msg string) {
	fmt.Fprintf(os.Stderr, "[%s] %s: %s\n", d.name, level, msg)
}

func (d *Delegate) send(b []byte, err error) {
	if err != nil {
		panic(err) // our own protocol bug: reported as a delegate failure
	}
	if err := d.dealer.Send(zmq4.NewMsg(b)); err != nil {
		panic(controllerLost{fmt.Sprintf("controller at %s: send failed: %v", d.addr, err)})
	}
	d.lastSent = time.Now()
}

func (d *Delegate) call(where string, f func() error) {
	if err := f(); err != nil {
		panic(routerFailure{fmt.Errorf("%v\n  in Router.%s", err, where)})
	}
}

// reader feeds a socket's messages to a channel until the socket closes.
func (d *Delegate) reader(s zmq4.Socket, control bool) {
	for {
		m, err := s.Recv()
		if err != nil {
			if control && d.ctx.Err() == nil {
				d.lost <- fmt.Errorf("controller at %s closed the link (controller lost)", d.addr)
			}
			return
		}
		if control {
			if len(m.Frames) != 1 {
				continue
			}
			d.control <- m.Frames[0]
		} else {
			d.data <- m.Frames
		}
	}
}

// Run takes part in one run from registration to Finish; returns the exit code. For an async
// node (AsyncRouter) the Delegate runs on a goroutine of its own and Main on the calling one,
// started once Initialize has returned; Run returns when both have ended.
func (d *Delegate) Run() int {
	app, ok := d.router.(AsyncRouter)
	if !ok || d.opt.Kind != Async {
		return d.run()
	}
	a := app.async()
	a.setAppRunning(true)
	d.initialized = make(chan struct{})
	done := make(chan int, 1)
	go func() {
		code := d.run()
		a.Finish("aborted: " + d.Err) // wakes WaitUntil if the Router's Finish was not called
		done <- code
	}()
	select {
	case <-d.initialized:
		runMain(app, d.name)
	case code := <-done:
		a.setAppRunning(false)
		return code
	}
	a.setAppRunning(false)
	return <-done
}

func (d *Delegate) run() (code int) {
	d.ctx, d.cancel = context.WithCancel(context.Background())
	signal.Notify(d.sigterm, syscall.SIGTERM)
	defer signal.Stop(d.sigterm)
	defer d.close()
	defer func() {
		r := recover()
		if r == nil {
			return
		}
		code = d.failed(r)
	}()
	d.dealer = zmq4.NewDealer(d.ctx, zmq4.WithDialerTimeout(d.opt.ConnectTimeout),
		zmq4.WithDialerRetry(50*time.Millisecond), zmq4.WithDialerMaxRetries(int(d.opt.ConnectTimeout/(50*time.Millisecond))))
	if err := d.dealer.Dial(d.addr); err != nil {
		panic(controllerLost{fmt.Sprintf("cannot connect to %s: %v", d.addr, err)})
	}
	go d.reader(d.dealer, true)
	d.lastHeard = time.Now()
	code = d.loop()
	d.linger()
	return code
}

func (d *Delegate) failed(r any) int {
	var code int
	finish := ""
	switch e := r.(type) {
	case *NodeError:
		d.Err = e.Msg
		finish = e.Msg
		abort := e.Code == blv1.ErrorCode_ERROR_CODE_RUN_ABORTED ||
			e.Code == blv1.ErrorCode_ERROR_CODE_TIMEOUT || e.Code == blv1.ErrorCode_ERROR_CODE_CONFLICT
		switch {
		case e.FromController && abort:
			d.log("ERROR", "run aborted by the controller: "+e.Msg)
			code = ExitAborted
		case e.FromController:
			d.log("ERROR", "refused by the controller: "+e.Msg)
			code = ExitProtocol
		default:
			d.log("ERROR", e.Msg)
			d.trySend(d.core.Error(e.Code, e.Msg))
			code = ExitProtocol
		}
	case controllerLost:
		d.Err, finish, code = e.msg, e.msg, ExitControllerLost
		d.log("ERROR", e.msg)
	case routerFailure:
		d.Err = e.Error()
		finish = strings.SplitN(e.Error(), "\n", 2)[0]
		d.log("ERROR", "router failed:\n"+e.Error())
		d.trySend(d.core.Error(blv1.ErrorCode_ERROR_CODE_NODE_FAILURE, e.Error()))
		code = ExitNodeFailure
	case error:
		if errors.Is(e, errTerminated) {
			d.Err, finish, code = "terminated", "terminated", ExitTerminated
			d.log("ERROR", "terminated by SIGTERM")
			break
		}
		d.Err, finish = "delegate failed: "+e.Error(), e.Error()
		d.log("ERROR", d.Err)
		d.trySend(d.core.Error(blv1.ErrorCode_ERROR_CODE_NODE_FAILURE, d.Err))
		code = ExitNodeFailure
	default:
		d.Err, finish = fmt.Sprint(r), fmt.Sprint(r)
		d.log("ERROR", "delegate failed: "+d.Err)
		code = ExitNodeFailure
	}
	d.router.Finish("aborted: " + finish)
	return code
}

func (d *Delegate) trySend(b []byte) {
	if d.dealer != nil {
		_ = d.dealer.Send(zmq4.NewMsg(b))
	}
}

func (d *Delegate) close() {
	d.cancel()
	for _, s := range []zmq4.Socket{d.sub, d.pub, d.dealer} {
		if s != nil {
			s.Close()
		}
	}
}

// linger stays a moment after FinishDone so that it leaves before the process ends.
func (d *Delegate) linger() {
	t := time.NewTimer(200 * time.Millisecond)
	defer t.Stop()
	for {
		select {
		case <-d.control:
		case <-d.lost:
			return
		case <-t.C:
			return
		}
	}
}

// receive decodes one control frame; nil for a heartbeat. Panics with the *NodeError.
func (d *Delegate) receive(b []byte) *blv1.Control {
	d.lastHeard = time.Now()
	c, err := d.core.ReceiveControl(b)
	if err != nil {
		panic(err)
	}
	if _, hb := c.Body.(*blv1.Control_Heartbeat); hb {
		return nil
	}
	return c
}

// keepalive sends a heartbeat when due and gives up a controller gone silent.
func (d *Delegate) keepalive() {
	if d.hbInterval == 0 {
		return
	}
	now := time.Now()
	if now.Sub(d.lastHeard) > d.hbTimeout && len(d.control) == 0 {
		panic(controllerLost{fmt.Sprintf("controller at %s silent for %.3g s (no heartbeat); giving up",
			d.addr, now.Sub(d.lastHeard).Seconds())})
	}
	if now.Sub(d.lastSent) >= d.hbInterval {
		d.send(d.core.Heartbeat())
	}
}

func (d *Delegate) slice(left time.Duration) time.Duration {
	if d.hbInterval > 0 && d.hbInterval < left {
		return d.hbInterval
	}
	return left
}

// wait returns a control frame (or nil) and data (or nil) within `timeout`.
func (d *Delegate) wait(timeout time.Duration, withData bool) ([]byte, [][]byte) {
	t := time.NewTimer(timeout)
	defer t.Stop()
	data := d.data
	if !withData {
		data = nil
	}
	select {
	case b := <-d.control:
		return b, nil
	case f := <-data:
		return nil, f
	case err := <-d.lost:
		select { // what arrived before the link ended (an Error) comes first
		case b := <-d.control:
			d.lost <- err
			return b, nil
		default:
			panic(controllerLost{err.Error()})
		}
	case <-d.sigterm:
		panic(errTerminated)
	case <-t.C:
		return nil, nil
	}
}

// next is the next control message (heartbeats absorbed), waiting at most `timeout`.
func (d *Delegate) next(timeout time.Duration) *blv1.Control {
	deadline := time.Now().Add(timeout)
	for {
		left := time.Until(deadline)
		if left <= 0 {
			panic(controllerLost{fmt.Sprintf("controller at %s silent for %.3g s; giving up", d.addr, timeout.Seconds())})
		}
		if b, _ := d.wait(d.slice(left), false); b != nil {
			if c := d.receive(b); c != nil {
				return c
			}
			if d.hbInterval > 0 { // the controller is alive (e.g. halted): wait on
				deadline = time.Now().Add(timeout)
			}
		}
		d.keepalive()
	}
}

func (d *Delegate) loop() int {
	d.send(d.core.Register())
	w := d.next(d.opt.ConnectTimeout).GetWelcome()
	d.hbInterval = time.Duration(w.GetHeartbeatIntervalMs()) * time.Millisecond
	d.hbTimeout = time.Duration(w.GetHeartbeatTimeoutMs()) * time.Millisecond
	if idle := time.Duration(w.GetIdleTimeoutMs()) * time.Millisecond; idle > d.idle {
		d.idle = idle
	}
	runID := w.GetRunId()
	for {
		c := d.next(d.idle)
		switch b := c.Body.(type) {
		case *blv1.Control_Initialize:
			in := b.Initialize
			if ms := in.GetIdleTimeoutMs(); ms > 0 {
				d.idle = time.Duration(ms) * time.Millisecond
			}
			d.connectData(in.GetFrontend(), in.GetBackend())
			d.ticks = in.GetTicks()
			ctx := Context{Name: d.name, ConfigJSON: in.GetConfigJson(), RunID: runID,
				DtNs: in.GetDtNs(), StartTimeNs: in.GetStartTimeNs(), Ticks: in.GetTicks(),
				Seed: in.GetSeed(), FirstTick: in.GetFirstTick()}
			d.call("Initialize", func() error { return d.router.Initialize(ctx) })
			if app, ok := d.router.(AsyncRouter); ok {
				app.async().afterInitialize(ctx)
			}
			if d.initialized != nil {
				d.initOnce.Do(func() { close(d.initialized) })
			}
			d.send(d.core.InitializeDone())
		case *blv1.Control_DesiredNamesRequest:
			d.send(d.core.DesiredNames(sortedKeys(d.router.Ports().Wants)))
		case *blv1.Control_MatchRequest:
			d.match(b.MatchRequest.GetNames())
		case *blv1.Control_ReadyCheck:
			d.readyCheck()
			d.send(d.core.ReadyDone())
			if d.opt.Kind == Listener {
				return d.listen()
			}
		case *blv1.Control_Tick:
			d.tick(b.Tick)
		case *blv1.Control_Inspect:
			d.send(d.core.InspectReply(d.router.Ports().inspect(b.Inspect)))
		case *blv1.Control_Finish:
			d.router.Finish(b.Finish.GetReason())
			d.send(d.core.FinishDone())
			return ExitOK
		}
	}
}

func (d *Delegate) match(names []string) {
	provides := d.router.Ports().Provides
	d.matched = map[string]string{}
	var types []protoreflect.MessageDescriptor
	for _, n := range names {
		if t, ok := provides[n]; ok {
			d.matched[n] = string(t.FullName())
			types = append(types, t)
		}
	}
	var fds []byte
	if len(types) > 0 {
		fds = DescriptorSet(types)
	}
	d.send(d.core.MatchReply(d.matched, fds))
}

func (d *Delegate) connectData(frontend, backend string) {
	// the token as PLAIN password, user name: this node's. One Security per socket: zmq4's
	// PLAIN forgets its credentials after its first handshake.
	opts := func() []zmq4.Option {
		if d.opt.Token == "" {
			return nil
		}
		return []zmq4.Option{zmq4.WithSecurity(plain.Security(d.name, d.opt.Token))}
	}
	d.pub = zmq4.NewPub(d.ctx, opts()...)
	if err := d.pub.Dial(frontend); err != nil {
		panic(controllerLost{fmt.Sprintf("cannot connect the PUB to %s: %v", frontend, err)})
	}
	d.sub = zmq4.NewSub(d.ctx, opts()...)
	if err := d.sub.Dial(backend); err != nil {
		panic(controllerLost{fmt.Sprintf("cannot connect the SUB to %s: %v", backend, err)})
	}
	go d.reader(d.sub, false)
}

func (d *Delegate) sendFrames(f [][]byte) {
	if err := d.pub.Send(zmq4.NewMsgFrom(f...)); err != nil {
		panic(controllerLost{fmt.Sprintf("publish failed: %v", err)})
	}
}

// readyCheck proves both data paths: our hello reaches the broker, its echo our SUB.
func (d *Delegate) readyCheck() {
	topics := d.core.Subscriptions()
	keep := map[string]bool{}
	for _, t := range topics {
		keep[string(t)] = true
	}
	for _, old := range d.core.PreviousSubscriptions() { // after a rematch
		if !keep[string(old)] {
			_ = d.sub.SetOption(zmq4.OptionUnsubscribe, string(old))
		}
	}
	for _, t := range topics {
		_ = d.sub.SetOption(zmq4.OptionSubscribe, string(t))
	}
	deadline := time.Now().Add(d.idle)
	for attempt := uint32(0); time.Now().Before(deadline); attempt++ {
		d.sendFrames(d.core.Hello(attempt))
		until := time.Now().Add(ProbeInterval)
		for left := time.Until(until); left > 0; left = time.Until(until) {
			b, f := d.wait(left, true)
			if b != nil {
				d.receive(b) // only a heartbeat or an Error can come now
			}
			d.keepalive()
			if f != nil && d.core.ReceiveData(f).Ready {
				return
			}
		}
	}
	panic(controllerLost{fmt.Sprintf("readiness probe not echoed within %.3g s", d.idle.Seconds())})
}

func (d *Delegate) publish(tNs int64, k uint64, send bool) [][][]byte {
	var out []Publication
	d.call("RouteOut", func() (err error) { out, err = d.router.RouteOut(tNs); return })
	for _, p := range out {
		if t, ok := d.matched[p.Name]; ok && t != p.Type {
			panic(routerFailure{fmt.Errorf("'%s' is a %s, matched as %s\n  in Router.RouteOut", p.Name, p.Type, t)})
		}
	}
	frames, err := d.core.PublishTick(out, k)
	if err != nil {
		panic(err)
	}
	if !send {
		return frames
	}
	for _, f := range frames {
		d.sendFrames(f)
	}
	return nil
}

func (d *Delegate) tick(t *blv1.Tick) {
	t0 := time.Now()
	k := t.GetTick()
	if d.core.NeedsPublish(k) {
		d.publish(t.GetSimTimeNs(), k, true)
	}
	msgs := d.tickData()
	wants := d.router.Ports().Wants
	for _, m := range msgs {
		if w, ok := wants[m.Name]; ok && string(w.FullName()) != m.Type {
			panic(badMessage("'%s' arrives as '%s', this node expects '%s'", m.Name, m.Type, w.FullName()))
		}
		d.call("RouteIn", func() error { return d.router.RouteIn(m) })
	}
	d.call("Step", func() error { return d.router.Step(t.GetSimTimeNs(), t.GetDtNs()) })
	var early [][][]byte
	if d.opt.Kind == Sync && !t.GetHold() && len(d.core.PublishNames()) > 0 && k+1 < d.ticks {
		// the state after this step is what the next Tick would publish: send it now (an
		// async node's application may still send: it publishes at the next Tick)
		early = d.publish(t.GetSimTimeNs()+t.GetDtNs(), k+1, !d.core.Batched())
	}
	d.send(d.core.Tock(uint64(time.Since(t0).Nanoseconds()), early))
}

func (d *Delegate) tickData() []Message {
	deadline := time.Now().Add(d.idle)
	for {
		for drained := false; !drained; {
			select {
			case f := <-d.data:
				d.core.ReceiveData(f)
			default:
				drained = true
			}
		}
		msgs, ok, err := d.core.TickData()
		if err != nil {
			panic(err)
		}
		if ok {
			return msgs
		}
		left := time.Until(deadline)
		if left <= 0 {
			panic(controllerLost{fmt.Sprintf("tick data from %v incomplete after %.3g s", d.core.Upstream(), d.idle.Seconds())})
		}
		b, f := d.wait(d.slice(left), true)
		if b != nil {
			d.receive(b) // only a heartbeat or an Error can come mid-tick
		}
		if f != nil {
			d.core.ReceiveData(f)
		}
		d.keepalive()
	}
}

// listen: after the readiness check, answer each Tick at once and hand over what arrives.
func (d *Delegate) listen() int {
	last := time.Now()
	for {
		timeout := d.idle
		if d.hbInterval > 0 {
			timeout = d.hbInterval
		}
		b, f := d.wait(timeout, true)
		d.keepalive()
		if f != nil {
			if r := d.core.ReceiveData(f); r.Message != nil {
				m := *r.Message
				d.call("RouteIn", func() error { return d.router.RouteIn(m) })
			}
			continue
		}
		if b == nil {
			if time.Since(last) > d.idle {
				panic(controllerLost{fmt.Sprintf("controller at %s silent for %.3g s", d.addr, d.idle.Seconds())})
			}
			continue
		}
		last = time.Now()
		c := d.receive(b)
		if c == nil {
			continue
		}
		switch x := c.Body.(type) {
		case *blv1.Control_Tick:
			d.send(d.core.Tock(0, nil))
			d.call("Step", func() error { return d.router.Step(x.Tick.GetSimTimeNs(), x.Tick.GetDtNs()) })
		case *blv1.Control_MatchRequest:
			d.match(x.MatchRequest.GetNames())
		case *blv1.Control_ReadyCheck:
			d.readyCheck()
			d.send(d.core.ReadyDone())
		case *blv1.Control_Inspect:
			d.send(d.core.InspectReply(d.router.Ports().inspect(x.Inspect)))
		case *blv1.Control_Finish:
			d.router.Finish(x.Finish.GetReason())
			d.send(d.core.FinishDone())
			return ExitOK
		}
	}
}
