package blacklion

import (
	"fmt"
	"sort"

	"google.golang.org/protobuf/proto"

	blv1 "blacklion.dev/go/pb/blacklion/v1"
)

// Kind of node: sync (cycle-driven), async (event-driven) or listener (never waited for).
type Kind int

// The NodeKind values of control.proto.
const (
	Sync     Kind = 1
	Async    Kind = 2
	Listener Kind = 3
)

func (k Kind) String() string {
	switch k {
	case Sync:
		return "sync"
	case Async:
		return "async"
	case Listener:
		return "listener"
	}
	return fmt.Sprintf("Kind(%d)", int(k))
}

// ParseKind reads "sync", "async" or "listener".
func ParseKind(s string) (Kind, error) {
	switch s {
	case "sync":
		return Sync, nil
	case "async":
		return Async, nil
	case "listener":
		return Listener, nil
	}
	return 0, fmt.Errorf("unknown node kind %q (sync, async or listener)", s)
}

// NodeError ends the run: refused or aborted by the controller (FromController), or a fault
// this node found (then it sends Error{Code}).
type NodeError struct {
	Code           blv1.ErrorCode
	Msg            string
	FromController bool
}

func (e *NodeError) Error() string { return e.Msg }

func badMessage(format string, a ...any) *NodeError {
	return &NodeError{Code: blv1.ErrorCode_ERROR_CODE_BAD_MESSAGE, Msg: fmt.Sprintf(format, a...)}
}

// Message is one received data message: the envelope with its payload.
type Message struct {
	Name, Publisher string
	Tick            uint64
	SimTimeNs       int64
	Seq             uint32
	Type            string
	Payload         []byte
	Count           uint32
}

// Publication is one outgoing message: name, fully qualified type, serialized payload.
type Publication struct {
	Name, Type string
	Payload    []byte
}

// Publish makes a Publication of a protobuf message, serialized deterministically.
func Publish(name string, m proto.Message) Publication {
	return Publication{name, string(m.ProtoReflect().Descriptor().FullName()), marshal(m)}
}

// Stats counts dropped data frames (NodeCore.stats of protocol/node.py).
type Stats struct{ Stale, Rejected, Unexpected, Duplicate uint64 }

// Core is the node side of the protocol without I/O: the Go twin of protocol/node.py's
// NodeCore. Control bytes and data frames in, frames out; it owns every rule.
type Core struct {
	Name       string
	Kind       Kind
	Language   string
	Host       string
	Pid        uint32
	Heartbeats bool
	Token      string
	wantBatch  bool
	batched    bool
	link       link

	publishNames []string
	publishSet   map[string]bool
	subscribe    map[string]string // name -> publisher
	upstream     []string
	previousSubs [][]byte
	tick         *uint64
	simTimeNs    int64
	dtNs         int64
	ready        bool
	publishedTo  *uint64 // last tick whose data went out
	published    uint32
	data         map[uint64]map[string][]Message
	eot          map[uint64]map[string]*blv1.EndOfTick
	delivered    *uint64
	stale        map[string][]string
	newlyStale   []string
	Stats        Stats
}

// NewCore makes a node's core; `batched` asks for batched ticks (not for listeners).
func NewCore(name string, kind Kind, batched bool) (*Core, error) {
	if !ValidName(name) {
		return nil, fmt.Errorf("node name %q does not match NAME_RE", name)
	}
	return &Core{Name: name, Kind: kind, Language: "go", wantBatch: batched && kind != Listener,
		link: link{"idle"}, subscribe: map[string]string{}, publishSet: map[string]bool{},
		data: map[uint64]map[string][]Message{}, eot: map[uint64]map[string]*blv1.EndOfTick{},
		stale: map[string][]string{}}, nil
}

// State of the control link.
func (c *Core) State() State { return c.link.state }

// Batched is true once Welcome accepted batched ticks.
func (c *Core) Batched() bool { return c.batched }

// PublishNames are the matched names this node publishes, sorted.
func (c *Core) PublishNames() []string { return c.publishNames }

// Upstream are the publishers whose EndOfTick this node reads.
func (c *Core) Upstream() []string { return c.upstream }

// Published counts data messages since the last Tock.
func (c *Core) Published() uint32 { return c.published }

// StalePublishers maps dropped publishers to the subscribed names lost with them.
func (c *Core) StalePublishers() map[string][]string { return c.stale }

// TakeNewlyStale returns the publishers that became stale since the last call.
func (c *Core) TakeNewlyStale() []string {
	s := c.newlyStale
	c.newlyStale = nil
	return s
}

func (c *Core) send(body *blv1.Control) ([]byte, error) {
	if err := c.link.step("node", controlField(body)); err != nil {
		return nil, err
	}
	return EncodeControl(body), nil
}

// Register is the first frame.
func (c *Core) Register() ([]byte, error) {
	return c.send(&blv1.Control{Body: &blv1.Control_Register{Register: &blv1.Register{
		Name: c.Name, Kind: blv1.NodeKind(c.Kind), ProtocolVersion: ProtocolVersion,
		Language: c.Language, Host: c.Host, Pid: c.Pid, Heartbeats: c.Heartbeats,
		Batched: c.wantBatch, Token: c.Token}}})
}

// Heartbeat says "I am alive".
func (c *Core) Heartbeat() ([]byte, error) {
	return c.send(&blv1.Control{Body: &blv1.Control_Heartbeat{Heartbeat: &blv1.Heartbeat{}}})
}

// InitializeDone answers Initialize.
func (c *Core) InitializeDone() ([]byte, error) {
	return c.send(&blv1.Control{Body: &blv1.Control_InitializeDone{InitializeDone: &blv1.InitializeDone{}}})
}

// DesiredNames answers DesiredNamesRequest: sorted, deduplicated, each checked.
func (c *Core) DesiredNames(names []string) ([]byte, error) {
	set := map[string]bool{}
	var out []string
	for _, n := range names {
		if !ValidName(n) {
			return nil, fmt.Errorf("message name %q does not match NAME_RE", n)
		}
		if !set[n] {
			set[n] = true
			out = append(out, n)
		}
	}
	sort.Strings(out)
	return c.send(&blv1.Control{Body: &blv1.Control_DesiredNames{DesiredNames: &blv1.DesiredNames{Names: out}}})
}

// MatchReply says which of the requested names this node publishes (name -> type).
func (c *Core) MatchReply(provides map[string]string, descriptorSet []byte) ([]byte, error) {
	if c.Kind == Listener && len(provides) > 0 {
		return nil, fmt.Errorf("a listener node does not publish")
	}
	r := &blv1.MatchReply{DescriptorSet: descriptorSet}
	for _, n := range sortedKeys(provides) {
		r.Provides = append(r.Provides, &blv1.ProvidedName{Name: n, Type: provides[n]})
	}
	return c.send(&blv1.Control{Body: &blv1.Control_MatchReply{MatchReply: r}})
}

// ReadyDone after the readiness probe came back.
func (c *Core) ReadyDone() ([]byte, error) {
	if !c.ready {
		return nil, fmt.Errorf("ReadyDone before the readiness probe came back")
	}
	return c.send(&blv1.Control{Body: &blv1.Control_ReadyDone{ReadyDone: &blv1.ReadyDone{}}})
}

// Tock ends the tick; `frames` (batched only) carry the next tick's early data.
func (c *Core) Tock(stepNs uint64, frames [][][]byte) ([]byte, error) {
	if len(frames) > 0 && !c.batched {
		return nil, fmt.Errorf("data in a Tock needs Welcome.batched")
	}
	var k uint64
	if c.tick != nil {
		k = *c.tick
	}
	t := &blv1.Tock{Tick: k, Published: c.published, StepNs: stepNs}
	for _, f := range frames {
		t.Frames = append(t.Frames, &blv1.DataFrame{Topic: f[0], Body: f[1]})
	}
	c.published = 0
	return c.send(&blv1.Control{Body: &blv1.Control_Tock{Tock: t}})
}

// FinishDone answers Finish.
func (c *Core) FinishDone() ([]byte, error) {
	return c.send(&blv1.Control{Body: &blv1.Control_FinishDone{FinishDone: &blv1.FinishDone{}}})
}

// InspectReply answers an Inspect.
func (c *Core) InspectReply(r *blv1.InspectReply) ([]byte, error) {
	return c.send(&blv1.Control{Body: &blv1.Control_InspectReply{InspectReply: r}})
}

// Error is the frame of an Error this node sends (it ends the link).
func (c *Core) Error(code blv1.ErrorCode, msg string) []byte {
	c.link.state = "closed"
	return EncodeControl(&blv1.Control{Body: &blv1.Control_Error{Error: &blv1.Error{
		Code: code, Message: msg, ProtocolVersion: ProtocolVersion}}})
}

// ReceiveControl decodes one control frame, checks it against the state table and adopts
// what it says. An Error from the controller comes back as a *NodeError (FromController).
func (c *Core) ReceiveControl(data []byte) (*blv1.Control, error) {
	m := &blv1.Control{}
	if err := proto.Unmarshal(data, m); err != nil {
		return nil, badMessage("from controller: undecodable control frame")
	}
	field := controlField(m)
	if field == "" {
		return nil, badMessage("from controller: a Control without body")
	}
	if err := c.link.step("controller", field); err != nil {
		return nil, badMessage("from controller: %v", err)
	}
	switch b := m.Body.(type) {
	case *blv1.Control_Welcome:
		if v := b.Welcome.GetProtocolVersion(); v != ProtocolVersion {
			return nil, &NodeError{Code: blv1.ErrorCode_ERROR_CODE_VERSION_MISMATCH, Msg: fmt.Sprintf(
				"controller speaks protocol version %d, this node speaks %d", v, ProtocolVersion)}
		}
		c.batched = c.wantBatch && b.Welcome.GetBatched()
	case *blv1.Control_Initialize:
		c.dtNs, c.simTimeNs = b.Initialize.GetDtNs(), b.Initialize.GetStartTimeNs()
		if b.Initialize.ConfigJson == "" {
			b.Initialize.ConfigJson = "{}"
		}
	case *blv1.Control_ReadyCheck:
		c.readyCheck(b.ReadyCheck)
	case *blv1.Control_Tick:
		t := b.Tick
		k := t.GetTick()
		c.tick, c.simTimeNs, c.dtNs = &k, t.GetSimTimeNs(), t.GetDtNs()
		if len(t.Frames) > 0 && !c.batched {
			return nil, badMessage("data in a Tick without Welcome.batched")
		}
		for _, f := range t.Frames {
			c.ReceiveData([][]byte{f.GetTopic(), f.GetBody()})
		}
	case *blv1.Control_Error:
		return nil, &NodeError{Code: b.Error.GetCode(), Msg: b.Error.GetMessage(), FromController: true}
	case *blv1.Control_Heartbeat, *blv1.Control_DesiredNamesRequest, *blv1.Control_MatchRequest,
		*blv1.Control_Finish, *blv1.Control_Inspect:
	default:
		return nil, badMessage("unexpected %s", field)
	}
	return m, nil
}

func (c *Core) readyCheck(rc *blv1.ReadyCheck) {
	c.previousSubs = nil
	if c.ready { // a rematch: unsubscribe what is gone, prove the new paths again
		c.previousSubs = c.Subscriptions()
	}
	c.ready = false
	c.stale = map[string][]string{}
	c.publishNames = append([]string(nil), rc.GetPublish()...)
	sort.Strings(c.publishNames)
	c.publishSet = map[string]bool{}
	for _, n := range c.publishNames {
		c.publishSet[n] = true
	}
	c.subscribe = map[string]string{}
	for _, s := range rc.GetSubscribe() {
		c.subscribe[s.GetName()] = s.GetPublisher()
	}
	c.upstream = append([]string(nil), rc.GetUpstream()...)
	sort.Strings(c.upstream)
}

// Subscriptions are the SUB prefixes in order: data topics, EOT topics, own ready topic last.
func (c *Core) Subscriptions() [][]byte {
	var t [][]byte
	for _, n := range sortedKeys(c.subscribe) {
		t = append(t, DataTopic(n))
	}
	if c.Kind != Listener {
		for _, p := range c.upstream {
			t = append(t, EotTopic(p))
		}
	}
	return append(t, ReadyTopic(c.Name))
}

// PreviousSubscriptions are the subscriptions before a rematch.
func (c *Core) PreviousSubscriptions() [][]byte { return c.previousSubs }

// Hello is the readiness probe.
func (c *Core) Hello(attempt uint32) [][]byte {
	return [][]byte{HelloTopic(c.Name), marshal(&blv1.Probe{Node: c.Name, Attempt: attempt})}
}

// NeedsPublish is false if tick k's data went out early.
func (c *Core) NeedsPublish(k uint64) bool {
	return len(c.publishNames) > 0 && (c.publishedTo == nil || *c.publishedTo < k)
}

// PublishTick makes the frames of one tick's messages (the current tick, or the next one when
// publishing early); unmatched names are skipped; an EndOfTick follows when a name has none.
func (c *Core) PublishTick(items []Publication, k uint64) ([][][]byte, error) {
	if c.State() != "ticking" {
		return nil, fmt.Errorf("publish outside a tick (state %s)", c.State())
	}
	cur := *c.tick
	if (k != cur && k != cur+1) || (c.publishedTo != nil && k <= *c.publishedTo) {
		return nil, fmt.Errorf("tick %d is not publishable now (current %d)", k, cur)
	}
	if len(c.publishNames) == 0 {
		return nil, nil
	}
	counts := map[string]uint32{}
	var kept []Publication
	for _, it := range items {
		if c.publishSet[it.Name] {
			kept = append(kept, it)
			counts[it.Name]++
		}
	}
	tNs := c.simTimeNs + int64(k-cur)*c.dtNs
	var frames [][][]byte
	for seq, p := range kept {
		env := &blv1.DataEnvelope{Name: p.Name, Publisher: c.Name, Tick: k, SimTimeNs: tNs,
			Seq: uint32(seq), Type: p.Type, Payload: p.Payload, Count: counts[p.Name]}
		frames = append(frames, [][]byte{DataTopic(p.Name), marshal(env)})
	}
	if len(counts) < len(c.publishNames) {
		eot := &blv1.EndOfTick{Publisher: c.Name, Tick: k}
		for _, n := range c.publishNames {
			eot.Counts = append(eot.Counts, &blv1.NameCount{Name: n, Count: counts[n]})
		}
		frames = append(frames, [][]byte{EotTopic(c.Name), marshal(eot)})
	}
	c.publishedTo = &k
	c.published += uint32(len(kept))
	return frames, nil
}

func (c *Core) isDelivered(k uint64) bool { return c.delivered != nil && k <= *c.delivered }

// DataResult of ReceiveData: the readiness echo, or a message (listeners only).
type DataResult struct {
	Ready   bool
	Message *Message
}

// ReceiveData feeds one data-plane message.
func (c *Core) ReceiveData(frames [][]byte) DataResult {
	f, err := parseFrames(frames)
	if err != nil {
		c.Stats.Rejected++
		return DataResult{}
	}
	switch f.kind {
	case kindReady:
		if f.probe.GetNode() == c.Name && c.State() == "readying" {
			c.ready = true
			return DataResult{Ready: true}
		}
		return DataResult{}
	case kindHello:
		c.Stats.Unexpected++
		return DataResult{}
	case kindEot:
		if c.Kind == Listener {
			return DataResult{}
		}
		e := f.eot
		if c.isDelivered(e.GetTick()) {
			c.Stats.Stale++
			return DataResult{}
		}
		if _, known := c.stale[e.GetPublisher()]; e.GetStale() && !known {
			names := []string{}
			for _, n := range sortedKeys(c.subscribe) {
				if c.subscribe[n] == e.GetPublisher() {
					names = append(names, n)
				}
			}
			c.stale[e.GetPublisher()] = names
			c.newlyStale = append(c.newlyStale, e.GetPublisher())
		}
		if c.eot[e.GetTick()] == nil {
			c.eot[e.GetTick()] = map[string]*blv1.EndOfTick{}
		}
		c.eot[e.GetTick()][e.GetPublisher()] = e
		return DataResult{}
	}
	e := f.envelope
	m := Message{e.GetName(), e.GetPublisher(), e.GetTick(), e.GetSimTimeNs(), e.GetSeq(),
		e.GetType(), e.GetPayload(), e.GetCount()}
	if c.Kind == Listener {
		return DataResult{Message: &m}
	}
	if pub, ok := c.subscribe[m.Name]; !ok || pub != m.Publisher {
		c.Stats.Unexpected++
		return DataResult{}
	}
	if c.isDelivered(m.Tick) {
		c.Stats.Stale++
		return DataResult{}
	}
	if c.data[m.Tick] == nil {
		c.data[m.Tick] = map[string][]Message{}
	}
	for _, x := range c.data[m.Tick][m.Publisher] {
		if x.Seq == m.Seq {
			c.Stats.Duplicate++
			return DataResult{}
		}
	}
	c.data[m.Tick][m.Publisher] = append(c.data[m.Tick][m.Publisher], m)
	return DataResult{}
}

// TickData returns the current tick's messages sorted by (publisher, seq) once complete, else
// nil, false; a *NodeError (DATA_LOSS) if more arrived than announced.
func (c *Core) TickData() ([]Message, bool, error) {
	if c.tick == nil || c.isDelivered(*c.tick) {
		return nil, false, nil
	}
	k := *c.tick
	eots, byPub := c.eot[k], c.data[k]
	for _, name := range sortedKeys(c.subscribe) {
		pub := c.subscribe[name]
		have, first := 0, uint32(0)
		for _, m := range byPub[pub] {
			if m.Name == name {
				if have == 0 {
					first = m.Count
				}
				have++
			}
		}
		var expected uint64
		if e, ok := eots[pub]; ok && e.GetStale() {
			expected = uint64(have) // the publisher was dropped: what arrived is all there is
		} else if ok {
			for _, nc := range e.GetCounts() {
				if nc.GetName() == name {
					expected = uint64(nc.GetCount())
					break
				}
			}
		} else if have > 0 {
			expected = uint64(first)
		} else {
			return nil, false, nil
		}
		if uint64(have) > expected {
			return nil, false, &NodeError{Code: blv1.ErrorCode_ERROR_CODE_DATA_LOSS, Msg: fmt.Sprintf(
				"tick %d: %d messages '%s' from '%s', %d announced", k, have, name, pub, expected)}
		}
		if uint64(have) < expected {
			return nil, false, nil
		}
	}
	out := []Message{}
	for _, pub := range sortedKeys(byPub) {
		msgs := byPub[pub]
		sort.Slice(msgs, func(i, j int) bool { return msgs[i].Seq < msgs[j].Seq })
		out = append(out, msgs...)
	}
	delete(c.data, k)
	delete(c.eot, k)
	c.delivered = &k
	return out, true, nil
}

func sortedKeys[V any](m map[string]V) []string {
	keys := make([]string, 0, len(m))
	for k := range m {
		keys = append(keys, k)
	}
	sort.Strings(keys)
	return keys
}
