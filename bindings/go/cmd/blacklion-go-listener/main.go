// Command blacklion-go-listener is a listener node, as the Rust and Java listener examples:
// it subscribes to the names of its config (`{ names = [...] }`, MassState), is never waited
// for, and at the end prints one JSON line to stdout: how many messages of each name it got,
// the newest tick it saw and how many Ticks it stepped (tests/test_conformance.py reads it).
package main

import (
	"encoding/json"
	"fmt"
	"os"

	blacklion "blacklion.dev/go"
	examplesv1 "blacklion.dev/go/pb/blacklion/examples/v1"
)

type listener struct {
	blacklion.Base
	got        map[string]uint64
	newestTick uint64
	steps      uint64
}

// NodeKind: a listener, also without --kind listener.
func (l *listener) NodeKind() blacklion.Kind { return blacklion.Listener }

func (l *listener) Initialize(ctx blacklion.Context) error {
	var c struct {
		Names *[]string `json:"names"`
	}
	if err := json.Unmarshal([]byte(ctx.ConfigJSON), &c); err != nil {
		return fmt.Errorf("config: %v", err)
	}
	if c.Names == nil {
		return fmt.Errorf("config: give names = [...]")
	}
	for _, n := range *c.Names {
		l.Want(n, &examplesv1.MassState{})
	}
	return nil
}

func (l *listener) RouteIn(m blacklion.Message) error {
	l.got[m.Name]++
	l.newestTick = max(l.newestTick, m.Tick)
	return nil
}

func (l *listener) Step(int64, int64) error {
	l.steps++
	return nil
}

func (l *listener) Finish(reason string) {
	b, _ := json.Marshal(map[string]any{"reason": reason, "got": l.got,
		"newest_tick": l.newestTick, "steps": l.steps})
	fmt.Println(string(b))
}

func main() {
	os.Exit(blacklion.RunNode(&listener{got: map[string]uint64{}}, os.Args[1:]))
}
