// Command blacklion-go-null-node is the Go twin of the Python null node
// (src/blacklion/nodes/null): one blacklion.bench.v1.Blob of payload_bytes zero bytes per tick
// on publish ("" = "<node>.out"), and the names in subscribe received. Config keys, defaults
// and the unknown-key refusal as the Python node type's; bench/delegates.py rings it.
package main

import (
	"fmt"
	"os"

	blacklion "blacklion.dev/go"
	benchv1 "blacklion.dev/go/pb/blacklion/bench/v1"
)

type config struct {
	PayloadBytes int      `json:"payload_bytes"`
	Publish      string   `json:"publish"`
	Subscribe    []string `json:"subscribe"`
}

type null struct {
	blacklion.Base
	out      string
	blob     *benchv1.Blob
	received int
}

func (n *null) Initialize(ctx blacklion.Context) error {
	c := config{PayloadBytes: 64}
	if err := blacklion.DecodeConfig(ctx, &c); err != nil {
		return err
	}
	if c.PayloadBytes < 0 {
		return fmt.Errorf("config.payload_bytes: must be >= 0")
	}
	n.out = c.Publish
	if n.out == "" {
		n.out = ctx.Name + ".out"
	}
	n.Provide(n.out, &benchv1.Blob{})
	for _, s := range c.Subscribe {
		n.Want(s, &benchv1.Blob{})
	}
	n.blob = &benchv1.Blob{Data: make([]byte, c.PayloadBytes)}
	return nil
}

func (n *null) RouteOut(int64) ([]blacklion.Publication, error) {
	return []blacklion.Publication{blacklion.Publish(n.out, n.blob)}, nil
}

func (n *null) RouteIn(blacklion.Message) error {
	n.received++
	return nil
}

func main() { os.Exit(blacklion.RunNode(&null{}, os.Args[1:])) }
