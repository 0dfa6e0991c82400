package blacklion

import (
	"errors"
	"reflect"
	"strings"
	"testing"
)

type testConfig struct {
	Publish   string    `json:"publish"`
	AtS       []float64 `json:"at_s"`
	Broken    bool      `json:"broken,omitempty"`
	Skipped   int       `json:"-"`
	Untagged  int
	unexposed int
}

func TestDecodeConfigFillsTheGivenKeysAndKeepsTheDefaults(t *testing.T) {
	c := testConfig{Publish: "ground.cmd", Untagged: 7}
	err := DecodeConfig(Context{ConfigJSON: `{"at_s": [0.3, 0.7], "broken": true}`}, &c)
	want := testConfig{Publish: "ground.cmd", AtS: []float64{0.3, 0.7}, Broken: true, Untagged: 7}
	if err != nil || !reflect.DeepEqual(c, want) {
		t.Fatalf("got %+v, %v; want %+v", c, err, want)
	}
	for _, empty := range []string{"", "{}"} { // "" is an empty table, as in the Python Delegate
		c := testConfig{Publish: "p"}
		if err := DecodeConfig(Context{ConfigJSON: empty}, &c); err != nil || c.Publish != "p" {
			t.Fatalf("%q: got %+v, %v", empty, c, err)
		}
	}
}

func TestDecodeConfigRefusesUnknownKeysNamingThemAndTheKnownOnes(t *testing.T) {
	c := testConfig{Publish: "ground.cmd"}
	// "-", an unexported field and another case than the tag's are no keys (encoding/json
	// would take "Publish" for "publish")
	cfg := `{"zeta": 1, "Skipped": 2, "unexposed": 3, "Publish": "x", "at_s": [1]}`
	err := DecodeConfig(Context{ConfigJSON: cfg}, &c)
	var u *UnknownKeysError
	if !errors.As(err, &u) {
		t.Fatalf("got %v, want an *UnknownKeysError", err)
	}
	if want := []string{"Publish", "Skipped", "unexposed", "zeta"}; !reflect.DeepEqual(u.Keys, want) {
		t.Errorf("keys %v, want %v", u.Keys, want)
	}
	const text = "config.Publish: unknown key (known: Untagged, at_s, broken, publish)"
	if err.Error() != text {
		t.Errorf("got %q, want %q", err, text)
	}
	if c.Publish != "ground.cmd" || c.AtS != nil {
		t.Errorf("a refused config changed the struct: %+v", c)
	}
}

func TestDecodeConfigTakesTheKeysOfAnEmbeddedStruct(t *testing.T) {
	type inner struct {
		Rate float64 `json:"rate"`
	}
	var c struct {
		inner
		Name string `json:"name"`
	}
	if err := DecodeConfig(Context{ConfigJSON: `{"rate": 2.5, "name": "n"}`}, &c); err != nil ||
		c.Rate != 2.5 || c.Name != "n" {
		t.Fatalf("got %+v, %v", c, err)
	}
	err := DecodeConfig(Context{ConfigJSON: `{"rat": 1}`}, &c)
	if err == nil || err.Error() != "config.rat: unknown key (known: name, rate)" {
		t.Fatalf("got %v", err)
	}
}

func TestDecodeConfigNamesBadJSONAndWrongTypes(t *testing.T) {
	var c testConfig
	for cfg, part := range map[string]string{
		`{"publish": 1}`: "config: json: cannot unmarshal number into Go struct field",
		`{"at_s": `:      "config: unexpected end of JSON input",
		`[1, 2]`:         "config: json: cannot unmarshal array",
	} {
		err := DecodeConfig(Context{ConfigJSON: cfg}, &c)
		if err == nil || !strings.HasPrefix(err.Error(), part) {
			t.Errorf("%s: got %v, want %q...", cfg, err, part)
		}
		var u *UnknownKeysError
		if errors.As(err, &u) {
			t.Errorf("%s: an UnknownKeysError", cfg)
		}
	}
	for _, v := range []any{c, nil, (*testConfig)(nil), new(int)} {
		if err := DecodeConfig(Context{}, v); err == nil ||
			!strings.Contains(err.Error(), "is not a pointer to a struct") {
			t.Errorf("%T: got %v", v, err)
		}
	}
}
