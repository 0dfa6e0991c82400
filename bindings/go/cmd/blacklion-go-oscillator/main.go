// Command blacklion-go-oscillator is one mass of examples/oscillators as a Go node: the same
// arithmetic as oscillator.py, operation for operation (each float64(...) keeps Go from fusing
// a multiply-add), so a run with it records the bytes of the all-Python run.
package main

import (
	"errors"
	"fmt"
	"os"
	"strings"

	blacklion "blacklion.dev/go"
	examplesv1 "blacklion.dev/go/pb/blacklion/examples/v1"
	"google.golang.org/protobuf/proto"
)

type params struct {
	Me       string  `json:"me"`
	Other    string  `json:"other"`
	MassKg   float64 `json:"mass_kg"`
	KWall    float64 `json:"k_wall_n_m"`
	KCouple  float64 `json:"k_couple_n_m"`
	X0       float64 `json:"x0_m"`
	V0       float64 `json:"v0_m_s"`
	Substeps int     `json:"substeps"`
}

type mass struct {
	blacklion.Base
	p         params
	out       string
	x, v, xo  float64
	haveOther bool
}

func (m *mass) accel(x, xo float64) float64 {
	return float64(float64(-m.p.KWall*x)-float64(m.p.KCouple*(x-xo))) / m.p.MassKg
}

// advance is RK4 over dt_s in p.substeps steps with the other mass held at xo.
func (m *mass) advance(dtS float64) {
	h := dtS / float64(m.p.Substeps)
	x, v, xo := m.x, m.v, m.xo
	for i := 0; i < m.p.Substeps; i++ {
		k1x, k1v := v, m.accel(x, xo)
		k2x, k2v := v+float64(float64(0.5*h)*k1v), m.accel(x+float64(float64(0.5*h)*k1x), xo)
		k3x, k3v := v+float64(float64(0.5*h)*k2v), m.accel(x+float64(float64(0.5*h)*k2x), xo)
		k4x, k4v := v+float64(h*k3v), m.accel(x+float64(h*k3x), xo)
		x += float64(float64(h/6) * (float64(k1x+float64(2*k2x)) + float64(2*k3x) + k4x))
		v += float64(float64(h/6) * (float64(k1v+float64(2*k2v)) + float64(2*k3v) + k4v))
	}
	m.x, m.v = x, v
}

func (m *mass) Initialize(ctx blacklion.Context) error {
	m.p = params{Me: "m1", Other: "m2", MassKg: 1, KWall: 1, KCouple: 0.5, Substeps: 10}
	if err := blacklion.DecodeConfig(ctx, &m.p); err != nil {
		var u *blacklion.UnknownKeysError
		if errors.As(err, &u) { // the words of oscillator.py (and of the other languages' twins)
			return fmt.Errorf("unknown oscillator config keys: ['%s']", strings.Join(u.Keys, "', '"))
		}
		return err
	}
	m.out = m.p.Me + ".state"
	m.Provide(m.out, &examplesv1.MassState{})
	m.Want(m.p.Other+".state", &examplesv1.MassState{})
	m.x, m.v = m.p.X0, m.p.V0
	m.Expose("x", blacklion.Float64Var(&m.x, true))
	m.Expose("v", blacklion.Float64Var(&m.v, true))
	m.Expose("k_couple_n_m", blacklion.Float64Var(&m.p.KCouple, true))
	return nil
}

func (m *mass) RouteOut(int64) ([]blacklion.Publication, error) {
	return []blacklion.Publication{blacklion.Publish(m.out,
		&examplesv1.MassState{PositionM: m.x, VelocityMS: m.v})}, nil
}

func (m *mass) RouteIn(msg blacklion.Message) error {
	var s examplesv1.MassState
	if err := proto.Unmarshal(msg.Payload, &s); err != nil {
		return err
	}
	m.xo, m.haveOther = s.GetPositionM(), true
	return nil
}

func (m *mass) Step(_, dtNs int64) error {
	if !m.haveOther {
		return fmt.Errorf("stepping without the other mass's state")
	}
	m.advance(float64(dtNs) / 1e9)
	return nil
}

func main() { os.Exit(blacklion.RunNode(&mass{}, os.Args[1:])) }
