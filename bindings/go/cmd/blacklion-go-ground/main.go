// Command blacklion-go-ground is an async node (a ground system), the Go twin of the C++ test
// node's ground role (cpp/tests/test_node.cpp): from its own goroutine it sends `publish`
// (default "ground.cmd") = MassState(position_m = i, velocity_m_s = sim time in s) at each sim
// time of `at_s`, receives the names of `subscribe`, and at the end writes
// {"reason", "seen", "sent_at_ns"} to `report` (if given). With `broken = true` its application
// fails at 0.3 s (the C++ broken-ground role): a node failure naming it. Other keys are refused.
package main

import (
	"encoding/json"
	"errors"
	"os"
	"time"

	blacklion "blacklion.dev/go"
	examplesv1 "blacklion.dev/go/pb/blacklion/examples/v1"
)

type config struct {
	Publish   string    `json:"publish"`
	Subscribe []string  `json:"subscribe"`
	AtS       []float64 `json:"at_s"`
	Report    string    `json:"report"`
	Broken    bool      `json:"broken"`
}

type ground struct {
	blacklion.AsyncBase
	c config
}

func (g *ground) Initialize(ctx blacklion.Context) error {
	g.c = config{Publish: "ground.cmd"}
	if err := blacklion.DecodeConfig(ctx, &g.c); err != nil {
		return err
	}
	g.Provide(g.c.Publish, &examplesv1.MassState{})
	for _, n := range g.c.Subscribe {
		g.Want(n, &examplesv1.MassState{})
	}
	return nil
}

func (g *ground) Main() error {
	const patience = 60 * time.Second
	if g.c.Broken {
		g.WaitUntil(300_000_000, patience)
		return errors.New("ground script bug")
	}
	sent := []int64{}
	for i, t := range g.c.AtS {
		if !g.WaitUntil(int64(t*1e9), patience) {
			break
		}
		now := g.SimTimeNs()
		g.Send(g.c.Publish, &examplesv1.MassState{PositionM: float64(i), VelocityMS: float64(now) / 1e9})
		sent = append(sent, now)
	}
	g.WaitUntil(1<<62, patience) // to the end of the run
	seen := 0
	for _, ok := g.PollInbox(); ok; _, ok = g.PollInbox() {
		seen++
	}
	if g.c.Report == "" {
		return nil
	}
	reason, _ := g.Finished()
	b, err := json.Marshal(struct {
		Reason   string  `json:"reason"`
		Seen     int     `json:"seen"`
		SentAtNs []int64 `json:"sent_at_ns"`
	}{reason, seen, sent})
	if err != nil {
		return err
	}
	return os.WriteFile(g.c.Report, b, 0o644)
}

func main() { os.Exit(blacklion.RunNode(&ground{}, os.Args[1:])) }
