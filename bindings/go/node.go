package blacklion

import (
	"fmt"
	"os"
	"strconv"
	"strings"
	"time"
)

// Args is a node's command line: --controller ADDR --name NAME [--kind K] [--timeout S]
// [--token-file F] (or --flag=value); BLACKLION_CONTROLLER and BLACKLION_NODE_NAME otherwise.
type Args struct {
	Name, Controller, TokenFile string
	Kind                        Kind // 0 without --kind: the Router's own (Kinded), else sync
	Timeout                     time.Duration
}

// ParseArgs reads the command line (os.Args[1:]); other arguments are refused.
func ParseArgs(argv []string) (Args, error) {
	a := Args{Timeout: 30 * time.Second}
	for i := 0; i < len(argv); i++ {
		key, val, has := strings.Cut(argv[i], "=")
		if !has {
			if i+1 >= len(argv) {
				return a, fmt.Errorf("%s needs a value", key)
			}
			i++
			val = argv[i]
		}
		var err error
		switch key {
		case "--controller":
			a.Controller = val
		case "--name":
			a.Name = val
		case "--token-file":
			a.TokenFile = val
		case "--kind":
			a.Kind, err = ParseKind(val)
		case "--timeout":
			var s float64
			s, err = strconv.ParseFloat(val, 64)
			a.Timeout = time.Duration(s * float64(time.Second))
		default:
			err = fmt.Errorf("unknown argument %s", key)
		}
		if err != nil {
			return a, err
		}
	}
	if a.Controller == "" {
		a.Controller = os.Getenv("BLACKLION_CONTROLLER")
	}
	if a.Name == "" {
		a.Name = os.Getenv("BLACKLION_NODE_NAME")
	}
	if a.Name == "" || a.Controller == "" {
		return a, fmt.Errorf("give --name and --controller (or BLACKLION_NODE_NAME, BLACKLION_CONTROLLER)")
	}
	return a, nil
}

// TokenFromEnv is the node's token: BLACKLION_NODE_TOKEN, else the file `tokenFile` names,
// else the file BLACKLION_NODE_TOKEN_FILE names; "" if none is set.
func TokenFromEnv(tokenFile string) (string, error) {
	if t := os.Getenv("BLACKLION_NODE_TOKEN"); t != "" {
		return t, nil
	}
	if tokenFile == "" {
		tokenFile = os.Getenv("BLACKLION_NODE_TOKEN_FILE")
	}
	if tokenFile == "" {
		return "", nil
	}
	b, err := os.ReadFile(tokenFile)
	if err != nil {
		return "", fmt.Errorf("%s: cannot read a token (%v)", tokenFile, err)
	}
	t := strings.TrimSpace(string(b))
	if t == "" || len(t) > 255 || strings.ContainsAny(t, " \t\n") {
		return "", fmt.Errorf("%s: not a token (one word of 1..255 characters)", tokenFile)
	}
	return t, nil
}

// RunNode runs `router` as a node to the end of the run and returns the exit code for
// os.Exit. CURVE is not available (go-zeromq/zmq4 has no CURVE): a CURVE run is refused.
func RunNode(router Router, argv []string) int {
	a, err := ParseArgs(argv)
	if err == nil && (os.Getenv("BLACKLION_CURVE_KEY") != "" || os.Getenv("BLACKLION_CURVE_SERVER_KEY") != "") {
		err = fmt.Errorf("CURVE is not supported by the Go Delegate (go-zeromq/zmq4 has no CURVE)")
	}
	var token string
	if err == nil {
		token, err = TokenFromEnv(a.TokenFile)
	}
	var d *Delegate
	if err == nil {
		d, err = NewDelegate(router, a.Name, a.Controller, Options{Kind: a.Kind,
			ConnectTimeout: a.Timeout, Token: token, Batched: os.Getenv("BLACKLION_BATCHED") != "0"})
	}
	if err != nil {
		fmt.Fprintf(os.Stderr, "run_node: %v\n", err)
		return ExitNodeFailure
	}
	return d.Run()
}
