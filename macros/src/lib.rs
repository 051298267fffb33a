//! `#[derive(Declared)]`: a skill declared once, on its struct.
//!
//! The struct's fields are its parameters (`#[param(..)]`) and blackboard
//! ports (`#[read(..)]`, `#[write(..)]`); every other field is the skill's
//! own state and starts at `Default::default()`. The derive writes
//! `sonotree_engine::skill::Declared`: the manifest (what the loader checks
//! procedure files against, `sonotree skills` prints and `sonotree schema`
//! completes) and the constructor from checked values. See
//! docs/adding-a-skill.md for a worked example.
//!
//! ```text
//! #[skill(name = "retract", needs = "arm", moves_in_contact, condition,
//!         guards_against = moves_in_contact, measures = "contact force", doc = "..",
//!         prepare = Self::prepare)]   // fn(&mut Self) -> Result<(), String>, at load
//! #[param(unit = LENGTH, default = "20 mm", range("1 mm", "200 mm"), capped_by = "max_speed",
//!         held_under("force_below", "max"), choice("a", "b"), name = "..", doc = "..")]
//! #[param(file)]   // on an Option<FileParam>: a file the skill reads, none unless given
//! #[read(ty = ValueType::Pose, name = POSE, optional, doc = "..")]
//! #[write(ty = ValueType::Pose, name = "pose", doc = "..")]
//! #[part]   // a field whose type implements sonotree_engine::skill::Part
//! ```
//!
//! A `#[part]` field declares what several skills declare alike (a
//! parameter and the ports it chooses between, say): its parameters go
//! where the field is, its ports after the struct's own.
//!
//! `prepare` runs once the fields are set, when the procedure is loaded: a
//! check across parameters, a worker thread started, a model loaded; its
//! error is reported at the skill's line in the file.
//!
//! A parameter's kind follows its field's type: `f64` (SI) or `Quantity`
//! with a `unit`, `u64`/`u32`/`usize` a count, `bool` a flag, `String` text
//! (or one of `choice(..)`), `Option<FileParam>` with `file` a file (resolved
//! relative to the procedure, read once and hashed by the loader, which
//! hands the skill those bytes). Docs default to the first paragraph of the doc
//! comment.

use proc_macro::TokenStream;
use proc_macro2::TokenStream as Tokens;
use quote::{format_ident, quote};
use syn::spanned::Spanned;
use syn::{Attribute, Data, DeriveInput, Expr, Fields, LitStr, Type, parse_macro_input};

#[proc_macro_derive(Declared, attributes(skill, param, read, write, part))]
pub fn derive_declared(input: TokenStream) -> TokenStream {
    let input = parse_macro_input!(input as DeriveInput);
    expand(&input).unwrap_or_else(syn::Error::into_compile_error).into()
}

/// The first paragraph of the doc comment, its lines joined by spaces.
fn doc_of(attrs: &[Attribute]) -> Option<String> {
    let mut lines = vec![];
    for a in attrs.iter().filter(|a| a.path().is_ident("doc")) {
        if let syn::Meta::NameValue(nv) = &a.meta
            && let Expr::Lit(syn::ExprLit { lit: syn::Lit::Str(s), .. }) = &nv.value
        {
            let line = s.value().trim().to_string();
            if line.is_empty() {
                if lines.is_empty() {
                    continue;
                }
                break;
            }
            lines.push(line);
        }
    }
    (!lines.is_empty()).then(|| lines.join(" "))
}

/// Two string literals in parentheses: `range("1 mm", "200 mm")`.
fn two_strings(meta: &syn::meta::ParseNestedMeta) -> syn::Result<(LitStr, LitStr)> {
    let content;
    syn::parenthesized!(content in meta.input);
    let a: LitStr = content.parse()?;
    content.parse::<syn::Token![,]>()?;
    let b: LitStr = content.parse()?;
    Ok((a, b))
}

fn expand(input: &DeriveInput) -> syn::Result<Tokens> {
    let ident = &input.ident;
    let Data::Struct(data) = &input.data else {
        return Err(syn::Error::new(input.span(), "#[derive(Declared)] is for structs"));
    };
    let en = quote!(::sonotree_engine);

    // The skill itself.
    let mut name: Option<LitStr> = None;
    let mut doc: Option<LitStr> = None;
    let mut flags: Vec<Tokens> = vec![];
    let mut prepare: Option<syn::Expr> = None;
    for attr in input.attrs.iter().filter(|a| a.path().is_ident("skill")) {
        attr.parse_nested_meta(|meta| {
            let key = meta.path.get_ident().map(|i| i.to_string()).unwrap_or_default();
            match key.as_str() {
                "name" => name = Some(meta.value()?.parse()?),
                "doc" => doc = Some(meta.value()?.parse()?),
                "prepare" => prepare = Some(meta.value()?.parse()?),
                "needs" => {
                    let cap: LitStr = meta.value()?.parse()?;
                    flags.push(quote!(.needs(#cap)));
                }
                "measures" => {
                    let what: LitStr = meta.value()?.parse()?;
                    flags.push(quote!(.measures(#what)));
                }
                "moves_in_contact" | "advances_catheter" | "delivers_energy" | "condition" => {
                    let f = format_ident!("{key}");
                    flags.push(quote!(.#f()));
                }
                "guards_against" => {
                    // `moves_in_contact` names `Hazard::MovesInContact`.
                    let hazard: syn::Ident = meta.value()?.parse()?;
                    let camel: String = hazard
                        .to_string()
                        .split('_')
                        .flat_map(|w| {
                            let mut letters = w.chars();
                            letters.next().into_iter().flat_map(char::to_uppercase).chain(letters)
                        })
                        .collect();
                    let variant = syn::Ident::new(&camel, hazard.span());
                    flags.push(quote!(.guards_against(#en::skill::Hazard::#variant)));
                }
                _ => return Err(meta.error("unknown skill attribute: expected name, doc, prepare, needs, measures, moves_in_contact, advances_catheter, delivers_energy, condition or guards_against")),
            }
            Ok(())
        })?;
    }
    let name = name.ok_or_else(|| syn::Error::new(input.span(), "#[skill(name = \"..\")] is required"))?;
    let doc = match doc {
        Some(d) => d,
        None => LitStr::new(
            &doc_of(&input.attrs).ok_or_else(|| {
                syn::Error::new(input.span(), "a skill needs a doc comment or #[skill(doc = \"..\")]")
            })?,
            input.span(),
        ),
    };

    // Its fields: parameters, ports and state.
    let named = match &data.fields {
        Fields::Named(fields) => Some(&fields.named),
        Fields::Unit => None,
        Fields::Unnamed(_) => return Err(syn::Error::new(input.span(), "#[derive(Declared)] needs named fields")),
    };
    let (mut specs, mut part_ports, mut inits) = (vec![], vec![], vec![]);
    for field in named.into_iter().flatten() {
        let fname = field.ident.as_ref().ok_or_else(|| syn::Error::new(field.span(), "unnamed field"))?;
        if field.attrs.iter().any(|a| a.path().is_ident("part")) {
            let ty = &field.ty;
            specs.push(quote!(let manifest = <#ty as #en::skill::Part>::params(manifest);));
            part_ports.push(quote!(let manifest = <#ty as #en::skill::Part>::ports(manifest);));
            inits.push(quote!(#fname: <#ty as #en::skill::Part>::build(params, ports)?));
            continue;
        }
        let param = field.attrs.iter().find(|a| a.path().is_ident("param"));
        let port = field.attrs.iter().find(|a| a.path().is_ident("read") || a.path().is_ident("write"));
        match (param, port) {
            (Some(_), Some(_)) => {
                return Err(syn::Error::new(field.span(), "a field is a parameter or a port, not both"));
            }
            (Some(attr), None) => {
                let (spec, init) = param_field(fname, &field.ty, &field.attrs, attr)?;
                specs.push(spec);
                inits.push(quote!(#fname: #init));
            }
            (None, Some(attr)) => {
                let (spec, init) = port_field(fname, &field.attrs, attr)?;
                specs.push(spec);
                inits.push(quote!(#fname: #init));
            }
            (None, None) => inits.push(quote!(#fname: ::core::default::Default::default())),
        }
    }

    let construct = if named.is_some() { quote!(#ident { #(#inits),* }) } else { quote!(#ident) };
    let prepare = prepare.map(|f| quote!(#f(&mut skill)?;));

    // Generic over the world: a skill is declared for whatever world it
    // implements `Skill` for.
    let (_, ty_generics, where_clause) = input.generics.split_for_impl();
    let mut where_clause = where_clause.cloned().unwrap_or_else(|| syn::parse_quote!(where));
    where_clause.predicates.push(syn::parse_quote!(#ident #ty_generics: #en::skill::Skill<__W> + 'static));
    let mut generics = input.generics.clone();
    generics.params.push(syn::parse_quote!(__W));
    let (ig, _, _) = generics.split_for_impl();
    Ok(quote! {
        impl #ig #en::skill::Declared<__W> for #ident #ty_generics #where_clause {
            fn manifest() -> #en::skill::Manifest {
                #[allow(unused_imports)]
                use #en::skill::{Manifest, ParamSpec};
                #[allow(unused_imports)]
                use #en::units::Dim;
                #[allow(unused_imports)]
                use #en::value::ValueType;
                let manifest = Manifest::new(#name, #doc);
                #(#specs)*
                #(#part_ports)*
                manifest #(#flags)*
            }
            fn build(params: &#en::skill::Params, ports: &#en::skill::Ports) -> ::core::result::Result<Self, ::std::string::String> {
                let _ = (params, ports);
                #[allow(unused_mut)]
                let mut skill = #construct;
                #prepare
                ::core::result::Result::Ok(skill)
            }
        }
    })
}

/// A parameter field: its `ParamSpec` and how it is read from `params`.
fn param_field(fname: &syn::Ident, ty: &Type, attrs: &[Attribute], attr: &Attribute) -> syn::Result<(Tokens, Tokens)> {
    let mut name = LitStr::new(&fname.to_string(), fname.span());
    let mut doc: Option<LitStr> = None;
    let mut unit: Option<syn::Ident> = None;
    let mut choice: Option<Vec<LitStr>> = None;
    let mut file = false;
    let mut extra: Vec<Tokens> = vec![];
    attr.parse_nested_meta(|meta| {
        let key = meta.path.get_ident().map(|i| i.to_string()).unwrap_or_default();
        match key.as_str() {
            "name" => name = meta.value()?.parse()?,
            "doc" => doc = Some(meta.value()?.parse()?),
            "unit" => unit = Some(meta.value()?.parse()?),
            "file" => file = true,
            "default" => {
                let d: LitStr = meta.value()?.parse()?;
                extra.push(quote!(.default(#d)));
            }
            "capped_by" => {
                let l: LitStr = meta.value()?.parse()?;
                extra.push(quote!(.capped_by(#l)));
            }
            "range" => {
                let (lo, hi) = two_strings(&meta)?;
                extra.push(quote!(.range(#lo, #hi)));
            }
            "held_under" => {
                let (skill, param) = two_strings(&meta)?;
                extra.push(quote!(.held_under(#skill, #param)));
            }
            "choice" => {
                let content;
                syn::parenthesized!(content in meta.input);
                let options = content.parse_terminated(|s| s.parse::<LitStr>(), syn::Token![,])?;
                choice = Some(options.into_iter().collect());
            }
            _ => return Err(meta.error(
                "unknown param attribute: expected name, doc, unit, default, range, capped_by, held_under, choice or file",
            )),
        }
        Ok(())
    })?;
    let doc = match doc.or_else(|| doc_of(attrs).map(|d| LitStr::new(&d, fname.span()))) {
        Some(d) => d,
        None => return Err(syn::Error::new(fname.span(), "a parameter needs a doc comment or doc = \"..\"")),
    };
    let type_name = match ty {
        Type::Path(p) => p.path.segments.last().map(|s| s.ident.to_string()).unwrap_or_default(),
        _ => String::new(),
    };
    let wrong_unit = |what: &str| syn::Error::new(ty.span(), format!("a {what} parameter takes no unit"));
    if file {
        if type_name != "Option" || unit.is_some() || choice.is_some() {
            return Err(syn::Error::new(ty.span(), "a file parameter is an Option<FileParam> (None when not given)"));
        }
        let spec = quote!(ParamSpec::file(#name, #doc));
        return Ok((quote!(let manifest = manifest.param(#spec #(#extra)*);), quote!(params.file(#name)?)));
    }
    let (spec, init) = match (type_name.as_str(), &unit, &choice) {
        ("f64", Some(u), None) => (quote!(ParamSpec::quantity(#name, Dim::#u, #doc)), quote!(params.si(#name)?)),
        ("Quantity", Some(u), None) => {
            (quote!(ParamSpec::quantity(#name, Dim::#u, #doc)), quote!(params.quantity(#name)?))
        }
        ("f64" | "Quantity", None, _) => {
            return Err(syn::Error::new(
                ty.span(),
                "a quantity parameter needs its unit: unit = LENGTH, FORCE, SPEED, ...",
            ));
        }
        ("u64", None, None) => (quote!(ParamSpec::count(#name, #doc)), quote!(params.count(#name)?)),
        ("u32" | "usize", None, None) => (
            quote!(ParamSpec::count(#name, #doc)),
            quote!(::core::convert::TryFrom::try_from(params.count(#name)?)
                .map_err(|_| ::std::format!("parameter '{}' is too large", #name))?),
        ),
        ("bool", None, None) => (quote!(ParamSpec::flag(#name, #doc)), quote!(params.flag(#name)?)),
        ("String", None, Some(options)) => {
            (quote!(ParamSpec::choice(#name, &[#(#options),*], #doc)), quote!(params.text(#name)?.to_string()))
        }
        ("String", None, None) => (quote!(ParamSpec::text(#name, #doc)), quote!(params.text(#name)?.to_string())),
        (_, Some(_), _) => return Err(wrong_unit("non-quantity")),
        (_, None, Some(_)) => return Err(syn::Error::new(ty.span(), "a choice parameter is a String")),
        _ => {
            return Err(syn::Error::new(
                ty.span(),
                "a parameter is f64 or Quantity (with a unit), u64, u32 or usize (a count), bool (a flag) or String (text or a choice)",
            ));
        }
    };
    Ok((quote!(let manifest = manifest.param(#spec #(#extra)*);), init))
}

/// A port field (a `Slot`): its `reads`/`writes` entry and its binding.
fn port_field(fname: &syn::Ident, attrs: &[Attribute], attr: &Attribute) -> syn::Result<(Tokens, Tokens)> {
    let writes = attr.path().is_ident("write");
    let mut name: Expr = syn::parse_str(&format!("{:?}", fname.to_string()))?;
    let mut ty: Option<Expr> = None;
    let mut doc: Option<LitStr> = None;
    let mut optional = false;
    attr.parse_nested_meta(|meta| {
        let key = meta.path.get_ident().map(|i| i.to_string()).unwrap_or_default();
        match key.as_str() {
            "name" => name = meta.value()?.parse()?,
            "ty" => ty = Some(meta.value()?.parse()?),
            "doc" => doc = Some(meta.value()?.parse()?),
            "optional" if !writes => optional = true,
            _ => return Err(meta.error("unknown port attribute: expected name, ty, doc or (for a read) optional")),
        }
        Ok(())
    })?;
    let ty = ty.ok_or_else(|| syn::Error::new(fname.span(), "a port needs its type: ty = ValueType::Pose, ..."))?;
    let doc = match doc.or_else(|| doc_of(attrs).map(|d| LitStr::new(&d, fname.span()))) {
        Some(d) => d,
        None => return Err(syn::Error::new(fname.span(), "a port needs a doc comment or doc = \"..\"")),
    };
    let method = match (writes, optional) {
        (true, _) => quote!(writes),
        (false, true) => quote!(reads_optional),
        (false, false) => quote!(reads),
    };
    Ok((quote!(let manifest = manifest.#method(#name, #ty, #doc);), quote!(ports.slot(#name)?)))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn expand_str(src: &str) -> Result<String, String> {
        let input: DeriveInput = syn::parse_str(src).map_err(|e| e.to_string())?;
        expand(&input).map(|t| t.to_string()).map_err(|e| e.to_string())
    }

    #[test]
    fn a_declaration_becomes_the_manifest_and_the_constructor() {
        let out = expand_str(
            r#"
            /// Lift the probe
            ///
            /// More about it.
            #[skill(name = "lift", needs = "arm", moves_in_contact)]
            struct Lift {
                /// How far
                #[param(unit = LENGTH, default = "20 mm", range("1 mm", "200 mm"), capped_by = "max_speed")]
                distance: f64,
                /// Where it ends
                #[write(ty = ValueType::Pose)]
                pose: Slot,
                #[part]
                choice: Choice,
                started_s: f64,
            }"#,
        )
        .expect("expands");
        for part in [
            "Manifest :: new (\"lift\" , \"Lift the probe\")",
            "ParamSpec :: quantity (\"distance\" , Dim :: LENGTH , \"How far\")",
            ". default (\"20 mm\") . range (\"1 mm\" , \"200 mm\") . capped_by (\"max_speed\")",
            "manifest . writes (\"pose\" , ValueType :: Pose , \"Where it ends\")",
            "< Choice as :: sonotree_engine :: skill :: Part > :: params (manifest)",
            "< Choice as :: sonotree_engine :: skill :: Part > :: ports (manifest)",
            "choice : < Choice as :: sonotree_engine :: skill :: Part > :: build (params , ports) ?",
            "manifest . needs (\"arm\") . moves_in_contact ()",
            "distance : params . si (\"distance\") ?",
            "pose : ports . slot (\"pose\") ?",
            "started_s : :: core :: default :: Default :: default ()",
        ] {
            assert!(out.contains(part), "{part} missing from {out}");
        }
    }

    #[test]
    fn a_bad_declaration_says_what_to_write() {
        let cases = [
            ("#[skill(name = \"s\")] struct S;", "a skill needs a doc comment"),
            ("/// d\nstruct S;", "#[skill(name = \"..\")] is required"),
            ("/// d\n#[skill(name = \"s\", fast)] struct S;", "unknown skill attribute"),
            ("/// d\n#[skill(name = \"s\")] struct S { /// x\n #[param(default = \"1\")] x: f64 }", "needs its unit"),
            ("/// d\n#[skill(name = \"s\")] struct S { #[param(unit = LENGTH)] x: f64 }", "needs a doc comment"),
            ("/// d\n#[skill(name = \"s\")] struct S { /// x\n #[param(unit = LENGTH)] x: bool }", "takes no unit"),
            (
                "/// d\n#[skill(name = \"s\")] struct S { /// x\n #[param(speed = 1)] x: f64 }",
                "unknown param attribute",
            ),
            ("/// d\n#[skill(name = \"s\")] struct S { /// x\n #[read(name = \"p\")] p: Slot }", "needs its type"),
            (
                "/// d\n#[skill(name = \"s\")] struct S { /// x\n #[write(ty = T, optional)] p: Slot }",
                "unknown port attribute",
            ),
            ("/// d\n#[skill(name = \"s\")] struct S(f64);", "needs named fields"),
        ];
        for (src, says) in cases {
            let err = expand_str(src).expect_err(src);
            assert!(err.contains(says), "{src}: {err}");
        }
    }
}
