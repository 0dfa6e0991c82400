package blacklion

import (
	"fmt"
	"math"
	"sort"
	"strconv"
	"strings"

	"google.golang.org/protobuf/proto"
	"google.golang.org/protobuf/reflect/protodesc"
	"google.golang.org/protobuf/reflect/protoreflect"
	"google.golang.org/protobuf/types/descriptorpb"

	blv1 "blacklion.dev/go/pb/blacklion/v1"
)

// Context is what the controller told the node at Initialize.
type Context struct {
	Name, ConfigJSON, RunID string
	DtNs, StartTimeNs       int64
	Ticks, Seed, FirstTick  uint64
}

// Router is the node-specific code. The Delegate calls, in this order: Initialize once; then
// per tick RouteOut -> RouteIn (per message, sorted by (publisher, seq)) -> Step; Finish once,
// also when the run is aborted. An error returned by any of them fails the node
// (Error{NODE_FAILURE}, exit code 1). Embed Base for the provides/wants/variables tables, or
// AsyncBase for an async node (AsyncRouter).
type Router interface {
	Ports() *Base
	Initialize(ctx Context) error
	RouteOut(tNs int64) ([]Publication, error)
	RouteIn(m Message) error
	Step(tNs, dtNs int64) error
	Finish(reason string)
}

// Kinded is a Router that says its own kind (a listener, an AsyncRouter): the kind it registers
// as when Options.Kind (the command line's --kind) is not given; otherwise Sync.
type Kinded interface {
	NodeKind() Kind
}

// Base holds what a Router publishes, wants and exposes; embed it (its methods do nothing).
type Base struct {
	Provides  map[string]protoreflect.MessageDescriptor
	Wants     map[string]protoreflect.MessageDescriptor
	Variables map[string]Variable
}

// Ports returns the tables.
func (b *Base) Ports() *Base { return b }

// Provide declares that this node publishes `name` as the type of `m`.
func (b *Base) Provide(name string, m proto.Message) {
	if b.Provides == nil {
		b.Provides = map[string]protoreflect.MessageDescriptor{}
	}
	b.Provides[name] = m.ProtoReflect().Descriptor()
}

// Want declares that this node receives `name` as the type of `m`.
func (b *Base) Want(name string, m proto.Message) {
	if b.Wants == nil {
		b.Wants = map[string]protoreflect.MessageDescriptor{}
	}
	b.Wants[name] = m.ProtoReflect().Descriptor()
}

// Expose makes a variable that blacklion ctl can peek and poke while the run is halted.
func (b *Base) Expose(name string, v Variable) {
	if b.Variables == nil {
		b.Variables = map[string]Variable{}
	}
	b.Variables[name] = v
}

// Initialize, RouteOut, RouteIn, Step, Finish: nothing to do.
func (b *Base) Initialize(Context) error              { return nil }
func (b *Base) RouteOut(int64) ([]Publication, error) { return nil, nil }
func (b *Base) RouteIn(Message) error                 { return nil }
func (b *Base) Step(int64, int64) error               { return nil }
func (b *Base) Finish(string)                         {}

// Variable is one named variable: its type, its value as text, and a setter from text (nil:
// read-only).
type Variable struct {
	Type string
	Get  func() string
	Set  func(text string) error
}

// Float64Var binds a float64; its text is Python's repr (the same bytes in a PokeRecord).
func Float64Var(p *float64, writable bool) Variable {
	v := Variable{Type: "float64", Get: func() string { return FloatText(*p) }}
	if writable {
		v.Set = func(s string) error {
			x, err := strconv.ParseFloat(strings.TrimSpace(s), 64)
			if err != nil {
				return fmt.Errorf("'%s' is not a float64", s)
			}
			*p = x
			return nil
		}
	}
	return v
}

// FloatText is Python's repr(float): the shortest text that reads back exactly, with ".0" for
// integral values and an exponent below 1e-4 and from 1e16 on.
func FloatText(x float64) string {
	switch {
	case math.IsNaN(x):
		return "nan"
	case math.IsInf(x, 1):
		return "inf"
	case math.IsInf(x, -1):
		return "-inf"
	}
	a := math.Abs(x)
	if a != 0 && (a < 1e-4 || a >= 1e16) {
		s := strconv.FormatFloat(x, 'e', -1, 64)
		mant, exp, _ := strings.Cut(s, "e")
		sign, digits := exp[:1], strings.TrimLeft(exp[1:], "0")
		if len(digits) < 2 {
			digits = fmt.Sprintf("%02s", digits)
		}
		return mant + "e" + sign + digits
	}
	s := strconv.FormatFloat(x, 'f', -1, 64)
	if !strings.Contains(s, ".") {
		s += ".0"
	}
	return s
}

func (b *Base) inspect(in *blv1.Inspect) *blv1.InspectReply {
	r := &blv1.InspectReply{Id: in.GetId()}
	names := sortedKeys(b.Variables)
	switch in.GetOp() {
	case blv1.InspectOp_INSPECT_OP_LIST:
		r.Ok = true
		for _, n := range names {
			v := b.Variables[n]
			r.Variables = append(r.Variables, &blv1.VariableInfo{Name: n, Type: v.Type,
				Value: v.Get(), Writable: v.Set != nil})
		}
		return r
	case blv1.InspectOp_INSPECT_OP_PEEK, blv1.InspectOp_INSPECT_OP_POKE:
	default:
		r.Error = "unknown inspect operation"
		return r
	}
	v, ok := b.Variables[in.GetVariable()]
	if !ok {
		r.Error = fmt.Sprintf("no variable '%s' (this node has: %s)", in.GetVariable(),
			strings.Join(names, ", "))
		return r
	}
	poke := in.GetOp() == blv1.InspectOp_INSPECT_OP_POKE
	if poke {
		if v.Set == nil {
			r.Error = fmt.Sprintf("variable '%s' is read-only", in.GetVariable())
			return r
		}
		if err := v.Set(in.GetValue()); err != nil {
			r.Error = fmt.Sprintf("bad value type: variable '%s' is %s, %v", in.GetVariable(),
				v.Type, err)
			return r
		}
	}
	r.Ok = true
	r.Variable = &blv1.VariableInfo{Name: in.GetVariable(), Type: v.Type, Value: v.Get(), Writable: poke}
	return r
}

// DescriptorSet is the serialized FileDescriptorSet of the types (dependencies first, each
// file once): MatchReply.descriptor_set.
func DescriptorSet(types []protoreflect.MessageDescriptor) []byte {
	sort.Slice(types, func(i, j int) bool { return types[i].FullName() < types[j].FullName() })
	fds := &descriptorpb.FileDescriptorSet{}
	seen := map[string]bool{}
	var add func(fd protoreflect.FileDescriptor)
	add = func(fd protoreflect.FileDescriptor) {
		if seen[fd.Path()] {
			return
		}
		imports := fd.Imports()
		for i := 0; i < imports.Len(); i++ {
			add(imports.Get(i).FileDescriptor)
		}
		seen[fd.Path()] = true
		fds.File = append(fds.File, protodesc.ToFileDescriptorProto(fd))
	}
	for _, t := range types {
		add(t.ParentFile())
	}
	return marshal(fds)
}
