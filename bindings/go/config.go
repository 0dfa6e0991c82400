package blacklion

import (
	"encoding/json"
	"fmt"
	"reflect"
	"sort"
	"strings"
)

// DecodeConfig decodes the node's config (ctx.ConfigJSON, the scenario's `config` table as
// JSON; "" is an empty table) into v, a pointer to a struct whose `json` tags name the keys.
// A key the config does not give keeps the value v holds, so set the defaults before.
//
// Why: encoding/json ignores a key that no field names, so a misspelt key would run the node on
// its default without a word. DecodeConfig refuses such a key, as the Python node types do
// (src/blacklion/fields.py): the error is an *UnknownKeysError, whose text is Python's,
// "config.KEY: unknown key (known: ...)". It is the one decoding every Go node shares, so each
// does not repeat the two passes (the keys, then the values) itself. Any other error is the
// config's JSON or a value of the wrong type ("config: ...").
func DecodeConfig(ctx Context, v any) error {
	rv := reflect.ValueOf(v)
	if rv.Kind() != reflect.Pointer || rv.IsNil() || rv.Elem().Kind() != reflect.Struct {
		return fmt.Errorf("DecodeConfig: %T is not a pointer to a struct", v)
	}
	text := ctx.ConfigJSON
	if text == "" {
		text = "{}"
	}
	var raw map[string]json.RawMessage
	if err := json.Unmarshal([]byte(text), &raw); err != nil {
		return fmt.Errorf("config: %v", err)
	}
	known := configKeys(rv.Elem().Type())
	var unknown []string
	for k := range raw {
		if !known[k] {
			unknown = append(unknown, k)
		}
	}
	if len(unknown) > 0 {
		e := &UnknownKeysError{Keys: unknown}
		for k := range known {
			e.Known = append(e.Known, k)
		}
		sort.Strings(e.Keys)
		sort.Strings(e.Known)
		return e
	}
	if err := json.Unmarshal([]byte(text), v); err != nil {
		return fmt.Errorf("config: %v", err)
	}
	return nil
}

// UnknownKeysError is DecodeConfig's refusal of config keys its struct does not name.
type UnknownKeysError struct {
	Keys  []string // the unknown keys, sorted
	Known []string // the struct's keys, sorted
}

// Error names the first unknown key and the known ones, as the Python node types do.
func (e *UnknownKeysError) Error() string {
	return fmt.Sprintf("config.%s: unknown key (known: %s)", e.Keys[0], strings.Join(e.Known, ", "))
}

// configKeys are the JSON keys of a struct's fields as encoding/json names them: the `json`
// tag's name, else the field's; "-" and unexported fields are none; an embedded struct without
// a tag gives its own fields.
func configKeys(t reflect.Type) map[string]bool {
	keys := map[string]bool{}
	for i := 0; i < t.NumField(); i++ {
		f := t.Field(i)
		tag := f.Tag.Get("json")
		name, _, _ := strings.Cut(tag, ",")
		if tag == "-" {
			continue
		}
		if f.Anonymous && name == "" {
			ft := f.Type
			if ft.Kind() == reflect.Pointer {
				ft = ft.Elem()
			}
			if ft.Kind() == reflect.Struct {
				for k := range configKeys(ft) {
					keys[k] = true
				}
				continue
			}
		}
		if !f.IsExported() {
			continue
		}
		if name == "" {
			name = f.Name
		}
		keys[name] = true
	}
	return keys
}
